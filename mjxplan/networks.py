"""The learned models: the dynamic-feasibility classifier and the state predictor / target
adjustment network (Flax MLPs), their Orbax checkpoints, and the jittable functions that the
search and users call.

- Classifier: MLP 4 x 64, ReLU -> 1 logit. Input: the 46 features of ``dataset`` (state, feet
  and targets in the base frame B_i). Feasibility score ``p = sigmoid(logit / 5)``.
- Predictor: MLP 3 x 128, ReLU -> next state (22, in B_i) + residual (12). Trained on
  successful transitions with the *achieved* contacts in place of the targets, so it answers
  "to land on these contacts, where does the robot end up, and by how much did the landing
  miss the command" (residual = achieved - commanded target). Target adjustment commands
  ``desired - residual`` (``adjustment_fn``).

Inputs are normalised with the training set's statistics (stored in the checkpoint); the
predictor's outputs are de-normalised the same way. A ``TrainedModel`` is a pytree: jit and vmap
the functions below over batches of any leading shape.

Shape legend: ``...`` any batch dims; ``4`` feet; ``22`` state; ``46`` features.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mjxplan import dataset
from mjxplan import geometry
from mjxplan import robot as robot_lib

CHECKPOINT_FORMAT = "mjxplan.checkpoint/1"
KINDS = ("classifier", "predictor")


class CheckpointError(ValueError):
    """A checkpoint that cannot be used (one-line message)."""


#: The feasibility score from which a transition counts as feasible: the search's pruning
#: threshold and the classifier metrics' operating point (the paper's t_feasible; a
#: checkpoint records its own, ``NetworkConfig.threshold``).
FEASIBLE_THRESHOLD = 0.65


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Architecture of one network, and what its training data spanned.

    ``height_range``: the largest commanded height above the ground in the training data (m,
    from the datasets' plan distributions); 0 for a predictor trained on level fields only,
    which then takes every contact to lie on the ground (``predict_transition`` ignores
    ``above_ground``).

    ``threshold``: a classifier's operating point, the feasibility score from which a
    transition counts as feasible (its training's ``TrainConfig.threshold``; the search prunes
    below it unless told otherwise, ``SearchConfig.t_feasible``).
    """

    kind: str = "classifier"
    hidden: tuple[int, ...] = (64, 64, 64, 64)
    height_range: float = 0.0
    threshold: float = FEASIBLE_THRESHOLD

    @property
    def outputs(self) -> int:
        return 1 if self.kind == "classifier" else dataset.STATE_DIM + 12


def default_network_config(kind: str) -> NetworkConfig:
    if kind not in KINDS:
        raise ValueError(f"unknown network kind {kind!r}; expected one of {', '.join(KINDS)}")
    return NetworkConfig(kind, (64,) * 4 if kind == "classifier" else (128,) * 3)


class MLP(nn.Module):
    """Dense ReLU layers, then a linear output layer."""

    hidden: Sequence[int]
    outputs: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(self.outputs)(x)


def module(config: NetworkConfig) -> MLP:
    return MLP(hidden=tuple(config.hidden), outputs=config.outputs)


@struct.dataclass
class TrainedModel:
    """A trained network with its normalisation (a pytree).

    Attributes:
      params: Flax parameters.
      x_mean, x_std: [46] input statistics.
      y_mean, y_std: [outputs] output statistics (identity for the classifier).
      config: the architecture (static).
    """

    params: Any
    x_mean: jax.Array
    x_std: jax.Array
    y_mean: jax.Array
    y_std: jax.Array
    config: NetworkConfig = struct.field(pytree_node=False)

    def apply_raw(self, x: jax.Array) -> jax.Array:
        """[..., 46] features -> [..., outputs] in natural units."""
        z = module(self.config).apply({"params": self.params}, (x - self.x_mean) / self.x_std)
        return z * self.y_std + self.y_mean


def _inputs(state: jax.Array, feet: jax.Array, targets: jax.Array) -> jax.Array:
    lead = state.shape[:-1]
    return jnp.concatenate([state, feet.reshape(lead + (12,)), targets.reshape(lead + (12,))], -1)


def score_transitions(model: TrainedModel, state: jax.Array, feet: jax.Array,
                      targets: jax.Array) -> jax.Array:
    """Feasibility logits of transitions.

    Args:
      model: a trained classifier.
      state: [..., 22] robot state in the base frame (``dataset.state_in_frame``).
      feet: [..., 4, 3] current contact points in the base frame.
      targets: [..., 4, 3] next footholds in the base frame.

    Returns:
      [...] logits; the feasibility score is ``sigmoid(logit / 5)``.
    """
    return model.apply_raw(_inputs(state, feet, targets))[..., 0]


def feasibility(logits: jax.Array) -> jax.Array:
    """The paper's feasibility score p = sigmoid(logit / 5)."""
    return jax.nn.sigmoid(logits / 5.0)


def predict_transition(model: TrainedModel, state: jax.Array, feet: jax.Array,
                       contacts: jax.Array, above_ground: jax.Array | None = None
                       ) -> tuple[jax.Array, jax.Array]:
    """Next state and landing residual of transitions that land on ``contacts``.

    Args:
      model: a trained predictor.
      state: [..., 22] robot state in the base frame.
      feet: [..., 4, 3] current contact points in the base frame.
      contacts: [..., 4, 3] the contacts to land on, base frame.
      above_ground: [..., 4] how far each contact floats above the ground under it (m);
        None: 0, the contacts lie on the ground (stones, level fields). Used by a model
        trained on such heights (``NetworkConfig.height_range`` > 0), ignored otherwise.

    Returns:
      next state [..., 22] (in the base frame before the transition) and residual
      [..., 4, 3] (achieved - commanded, base-frame axes).

    The predictor learns on flat ground, where every current contact lies on one plane, so
    its inputs are put on one plane here: every contact's height becomes the mean height of
    the current feet, plus ``above_ground``. Fed the stones' real height differences (up to
    4 cm, never seen in training) its residuals hardly correlated with the controller's
    (measured on the verified plans of seeds 0-3, ratio 0.50, jump: correlation 0.3 as given,
    0.6-0.8 on the plane). Level-field data (``collect --height 0``) teaches it targets that
    lie on the ground; data with commanded heights (the default plans) teaches it targets
    that float above or below the ground, which the foot never meets (the shipped jump
    predictor learned from both, the trot's from level data only: ``assets/checkpoints``).
    """
    plane = jnp.mean(feet[..., 2], axis=-1, keepdims=True)                  # [..., 1]
    knows = above_ground is not None and model.config.height_range > 0
    lifted = plane + above_ground if knows else plane
    feet, contacts = feet.at[..., 2].set(plane), contacts.at[..., 2].set(lifted)
    y = model.apply_raw(_inputs(state, feet, contacts))
    return y[..., dataset.STATE], y[..., dataset.RESIDUAL].reshape(y.shape[:-1] + (4, 3))


def adjustment_fn(model: TrainedModel, ground_height=None):
    """A ``rollout`` target-adjustment hook: commands ``target - residual`` so that the feet
    land on the plan's targets (``rollout.ResidualFn``).

    ``ground_height``: ``xy [4, 2] -> [4]`` heights of the ground under the targets (world),
    e.g. ``lambda xy: jnp.zeros(4)`` on flat ground; None: the targets lie on the ground.

    Only the horizontal part is adjusted: the height a foot lands at is set by the ground or
    stone under it, so a vertical residual (large on flat ground when targets are given
    heights, as in the benchmark plans) must not be fed back.
    """

    def fn(rs: robot_lib.RobotState, feet: jax.Array, targets: jax.Array) -> jax.Array:
        yaw = geometry.heading_yaw(rs.quat)
        state = dataset.state_in_frame(rs, yaw)
        above = None if ground_height is None else targets[:, 2] - ground_height(targets[:, :2])
        _, residual = predict_transition(model, state, geometry.to_frame(feet, rs.pos, yaw),
                                         geometry.to_frame(targets, rs.pos, yaw), above)
        world = geometry.from_frame(residual, jnp.zeros(3), yaw)               # axes only
        return -world * jnp.asarray([1.0, 1.0, 0.0])

    return fn


# --------------------------------------------------------------------------------------------
# Checkpoints (Orbax).


def height_range(datasets) -> float:
    """The largest commanded target height of the described datasets (a checkpoint's
    ``dataset`` metadata: one manifest summary or a list of them; 0 when absent)."""
    described = datasets if isinstance(datasets, list) else [datasets or {}]
    return max([float((d.get("plans") or {}).get("height") or 0.0) for d in described],
               default=0.0)


def init_params(config: NetworkConfig, key: jax.Array, inputs: int = dataset.FEATURE_DIM) -> Any:
    """Fresh parameters of a network of ``inputs`` features (the transition features unless
    told otherwise: an experiment may add its own)."""
    return module(config).init(key, jnp.zeros((1, inputs)))["params"]


def save(path: str | Path, model: TrainedModel, extra: dict[str, Any] | None = None) -> None:
    """Writes ``model`` as an Orbax checkpoint directory with its config, the feature schema
    and the normalisation statistics."""
    import orbax.checkpoint as ocp
    path = Path(path).resolve()
    meta = {"format": CHECKPOINT_FORMAT, "feature_schema": dataset.FEATURE_SCHEMA,
            "feature_names": dataset.FEATURE_NAMES, "kind": model.config.kind,
            "hidden": list(model.config.hidden), **(extra or {})}
    tree = {"params": model.params, "x_mean": model.x_mean, "x_std": model.x_std,
            "y_mean": model.y_mean, "y_std": model.y_std}
    tree = jax.tree.map(np.asarray, tree)
    with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as ckpt:
        ckpt.save(path, args=ocp.args.Composite(arrays=ocp.args.StandardSave(tree),
                                                meta=ocp.args.JsonSave(meta)), force=True)


def read_meta(path: str | Path) -> dict[str, Any]:
    """The checkpoint's metadata (JSON), checked for format and feature schema."""
    path = Path(path)
    meta_file = path / "meta" / "metadata"
    if not path.is_dir():
        raise CheckpointError(f"checkpoint {path} not found (expected a directory)")
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, json.JSONDecodeError):
        raise CheckpointError(f"checkpoint {path} is damaged or not an mjxplan checkpoint "
                              "(unreadable meta/metadata)") from None
    if meta.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"checkpoint {path}: format {meta.get('format')!r}, expected "
                              f"{CHECKPOINT_FORMAT!r}")
    if meta.get("feature_schema") != dataset.FEATURE_SCHEMA:
        raise CheckpointError(f"checkpoint {path}: feature schema {meta.get('feature_schema')}"
                              f" does not match this mjxplan's {dataset.FEATURE_SCHEMA}")
    if meta.get("kind") not in KINDS:
        raise CheckpointError(f"checkpoint {path}: unknown network kind {meta.get('kind')!r}")
    return meta


def load(path: str | Path, kind: str | None = None) -> TrainedModel:
    """Loads a checkpoint written by ``save``.

    Raises:
      CheckpointError: missing, damaged, another feature schema, or another kind than ``kind``.
    """
    import orbax.checkpoint as ocp
    path = Path(path).resolve()
    meta = read_meta(path)
    if kind is not None and meta["kind"] != kind:
        raise CheckpointError(f"checkpoint {path} holds a {meta['kind']}, not a {kind}")
    config = NetworkConfig(meta["kind"], tuple(int(h) for h in meta["hidden"]),
                           height_range(meta.get("dataset")),
                           float((meta.get("train_config") or {}).get("threshold",
                                                                      FEASIBLE_THRESHOLD)))
    params = init_params(config, jax.random.key(0))
    n_out = config.outputs
    target = {"params": params, "x_mean": np.zeros(dataset.FEATURE_DIM, np.float32),
              "x_std": np.zeros(dataset.FEATURE_DIM, np.float32),
              "y_mean": np.zeros(n_out, np.float32), "y_std": np.zeros(n_out, np.float32)}
    target = jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.float32), target)
    # a read that involves this process alone: with several processes (jax.distributed),
    # orbax's default syncs them all, and one loading while the others do not waited for
    # them, then failed (gloo's 30 s GetKeyValue timeout; measured, orbax 0.12.13)
    alone = ocp.options.MultiprocessingOptions(primary_host=jax.process_index(),
                                               active_processes={jax.process_index()})
    try:
        with ocp.Checkpointer(ocp.CompositeCheckpointHandler(),
                              multiprocessing_options=alone) as ckpt:
            tree = ckpt.restore(path, args=ocp.args.Composite(
                arrays=ocp.args.StandardRestore(target)))["arrays"]
    except Exception as e:                                          # noqa: BLE001 (orbax errors vary)
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(f"checkpoint {path} is damaged or does not match its config: "
                              f"{first[:200]}") from None
    tree = jax.tree.map(jnp.asarray, tree)
    return TrainedModel(params=tree["params"], x_mean=tree["x_mean"], x_std=tree["x_std"],
                        y_mean=tree["y_mean"], y_std=tree["y_std"], config=config)


#: The shipped network sets: ``randomized`` (the default, trained on randomized plants,
#: ``assets/checkpoints/GAIT``) and ``ideal`` (trained on the ideal plant, the networks of the
#: results before plants, ``assets/checkpoints/ideal/GAIT``).
NETWORK_SETS = ("randomized", "ideal")


def default_checkpoint(gait: str, kind: str, networks: str = "randomized") -> Path:
    """The checkpoint of ``gait`` and ``kind`` in the network set ``networks``: a shipped set
    (``NETWORK_SETS``) or a directory written by ``python -m mjxplan.train --out DIR``
    (``DIR/KIND``)."""
    root = robot_lib.assets_dir() / "checkpoints"
    if networks == "randomized":
        return root / gait / kind
    if networks in NETWORK_SETS:
        return root / networks / gait / kind
    return Path(networks) / kind


def load_default(gait: str, kind: str, networks: str = "randomized") -> TrainedModel:
    """``load`` of ``default_checkpoint``; a checkpoint of another gait is refused.

    Raises:
      CheckpointError: missing, damaged, mismatched, or trained on another gait.
    """
    path = default_checkpoint(gait, kind, networks)
    if not path.exists():
        where = (f"shipped {networks!r} set" if networks in NETWORK_SETS
                 else f"network directory {networks!r}")
        raise CheckpointError(f"no {kind} checkpoint for gait {gait!r} in the {where} ({path})")
    trained_on = read_meta(path).get("gait")
    if trained_on not in (None, gait):
        raise CheckpointError(f"checkpoint {path} was trained on the {trained_on}, not the "
                              f"{gait}")
    return load(path, kind)


def kinds_used(method: str, adjust: bool) -> tuple[str, ...]:
    """The networks a search of pruning ``method`` (kin, dyn) with or without target adjustment
    loads: the classifier for learned pruning, the predictor for adjustment."""
    return (("classifier",) if method == "dyn" else ()) + (("predictor",) if adjust else ())


def digest(files: Sequence[tuple[str, bytes]]) -> str:
    """The fingerprint of a set of files, (name, content) pairs: the first 12 hex digits of
    the SHA-256 of the names and contents in name order ("" for no files)."""
    if not files:
        return ""
    import hashlib
    h = hashlib.sha256()
    for name, content in sorted(files):
        h.update(f"{name}\0{len(content)}\0".encode())
        h.update(content)
    return h.hexdigest()[:12]


def checkpoint_files(path: str | Path, name: str) -> list[tuple[str, bytes]]:
    """The files of the checkpoint directory ``path`` as ``digest``'s pairs, named
    ``NAME/relative path``."""
    path = Path(path)
    return [(f"{name}/{p.relative_to(path).as_posix()}", p.read_bytes())
            for p in sorted(path.rglob("*")) if p.is_file()]


def fingerprint(gait: str, networks: str, method: str, adjust: bool) -> str:
    """The content fingerprint (``digest``) of the checkpoints a search of ``gait``, network
    set ``networks``, pruning ``method`` and ``adjust`` loads: the same for the same files,
    another as soon as one is retrained; "" for a search that loads none (kin without
    adjustment). Recorded with every search result (``records``), so results of other
    networks are told apart, and a rerun after retraining searches again."""
    files = []
    for kind in kinds_used(method, adjust):
        path = default_checkpoint(gait, kind, networks)
        if not path.is_dir():
            raise CheckpointError(f"no {kind} checkpoint for gait {gait!r} at {path}")
        files += checkpoint_files(path, kind)
    return digest(files)
