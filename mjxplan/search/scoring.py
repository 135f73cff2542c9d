"""The search heuristics and the batched learned scoring of successors (DESIGN.md §8).

``h = h_goal + alpha h_safety + beta h_accuracy``: ``h_goal`` rewards stances near the goal,
``h_safety`` is the classifier's feasibility score, ``h_accuracy`` rewards transitions whose
predicted target residual is small. ``score_successors`` evaluates all M successors of one
search node in one batch: the classifier's logits, the predictor's residuals and the predicted
robot state after each transition (which the search carries down the tree). ``Scorer`` is its
jitted, shape-bucketed host wrapper.

The heuristics work on numpy arrays (the host search loop) and on JAX arrays (jit / vmap).
Shape legend: ``S`` stones, ``M`` successors, ``4`` feet.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np

from mjxplan import dataset
from mjxplan import geometry
from mjxplan import networks
from mjxplan import robot as robot_lib


def _xp(x):
    return jnp if isinstance(x, jax.Array) else np


def _sigmoid(x):
    return 1.0 / (1.0 + _xp(x).exp(-x))


def h_goal(centers, succ, goal, d_max: float):
    """sigma(5 * mean_j(1 - |c_s'[j] - c_goal[j]| / d_max)) for successors [..., 4].

    Args:
      centers: [S, 3] stone centres; succ: [..., 4] stone indices; goal: [4] stone indices;
      d_max: the largest distance between two present stones (m).
    """
    xp = _xp(centers)
    d = xp.linalg.norm(centers[succ] - centers[goal], axis=-1)
    return _sigmoid(5.0 * xp.mean(1.0 - d / d_max, axis=-1))


def h_safety(logits):
    """sigma(logit / 5): the classifier's feasibility score (``networks.feasibility``, here
    also on host numpy arrays)."""
    return _sigmoid(logits / 5.0)


def h_accuracy(residual):
    """sigma((1 / (sum_j |residual_j| + 1e-12)) / 5) for residuals [..., 4, 3] (m)."""
    xp = _xp(residual)
    total = xp.sum(xp.linalg.norm(residual, axis=-1), axis=-1)
    return _sigmoid((1.0 / (total + 1e-12)) / 5.0)


def score_successors(classifier: networks.TrainedModel, predictor: networks.TrainedModel,
                     kin: robot_lib.LegKinematics, foot_radius: float, state: jax.Array,
                     base_pos: jax.Array, yaw: jax.Array, feet: jax.Array,
                     targets: jax.Array) -> dict[str, jax.Array]:
    """Scores M successor transitions from one predicted robot state, in one batch.

    Args:
      state: [22] predicted robot state in its own heading frame.
      base_pos: [3], yaw: [] predicted base position and heading (world).
      feet: [4, 3] current contact points (world).
      targets: [M, 4, 3] successor contact points (world).

    Returns:
      logits [M]; residual [M, 4, 3] (base-frame axes); and each successor's predicted
      ``next_state`` [M, 22] (own frame), ``next_pos`` [M, 3], ``next_yaw`` [M]. The base
      position after a transition is the mean over the feet of target - R FK(q) (paper eq. 1).
    """
    feet_b = geometry.to_frame(feet, base_pos, yaw)
    tgt_b = geometry.to_frame(targets, base_pos, yaw)
    m = targets.shape[0]
    st = jnp.broadcast_to(state, (m, dataset.STATE_DIM))
    fb = jnp.broadcast_to(feet_b, (m, 4, 3))
    logits = networks.score_transitions(classifier, st, fb, tgt_b)
    nxt, residual = networks.predict_transition(predictor, st, fb, tgt_b)

    def pose(ns, tgt):
        own, dyaw = dataset.reframe_state(ns)
        quat = ns[dataset.QUAT]
        q_rel = quat / jnp.linalg.norm(quat)
        rot = geometry.rot_z(yaw) @ geometry.quat_to_mat(q_rel)            # world
        q = ns[dataset.JOINTS].reshape(4, 3)
        centres = tgt + jnp.asarray([0.0, 0.0, foot_radius])
        fk = robot_lib.forward_kinematics(kin, q)                           # [4, 3] base frame
        pos = jnp.mean(centres - fk @ rot.T, axis=0)
        return own, pos, yaw + dyaw

    own, pos, new_yaw = jax.vmap(pose)(nxt, targets)
    return {"logits": logits, "residual": residual, "next_state": own, "next_pos": pos,
            "next_yaw": new_yaw}


#: Successor-batch sizes compiled for ``Scorer`` (a node's M successors are padded up to the
#: next one; larger counts get their own power of two).
BUCKETS = (16, 32, 64, 128, 256, 512, 1024)
#: ... and, for the paper's kinematic envelope, these too: its nodes have about 1 100
#: successors (median over the nodes of 20 terrains' searches, CPU; up to 5 368), so without
#: them the first larger node of a search would compile inside its wall time (2.4 s each).
PAPER_BUCKETS = BUCKETS + (2048, 4096, 8192)


def bucket(m: int) -> int:
    """The compiled batch size that holds ``m`` successors."""
    return max(BUCKETS[0], 1 << (m - 1).bit_length())


class Scorer:
    """``score_successors`` jitted for one robot and pair of networks, on host arrays.

    Successors are padded to a ``bucket`` size (few compiled shapes). Host arrays go in as numpy
    and come back in one ``device_get``: per-array conversions and transfers took most of a
    search's host time (profiled, trot, 1 500 iterations). ``device``: where it runs (None:
    JAX's default device); the networks are placed there, and the scoring follows them.
    """

    def __init__(self, robot: robot_lib.Robot, classifier: networks.TrainedModel,
                 predictor: networks.TrainedModel, device: jax.Device | None = None):
        if device is not None:
            classifier, predictor = jax.device_put((classifier, predictor), device)
        self.classifier, self.predictor = classifier, predictor
        kin, radius = robot.kin, robot.foot_radius
        self._fn = jax.jit(lambda c, p, *a: score_successors(c, p, kin, radius, *a))
        self._compiled: set[int] = set()

    def compile(self, sizes: tuple[int, ...] = BUCKETS) -> float:
        """Compiles the batch ``sizes`` not compiled yet (``BUCKETS``, or ``PAPER_BUCKETS``);
        returns the seconds."""
        t0 = time.perf_counter()
        f32 = np.float32
        for m in sorted(set(sizes) - self._compiled):
            self._fn(self.classifier, self.predictor, np.zeros(dataset.STATE_DIM, f32),
                     np.zeros(3, f32), f32(0), np.zeros((4, 3), f32), np.zeros((m, 4, 3), f32))
            self._compiled.add(m)
        return time.perf_counter() - t0

    def ready(self, sizes: tuple[int, ...]) -> bool:
        """Every batch size of ``sizes`` is compiled."""
        return set(sizes) <= self._compiled

    def __call__(self, state: np.ndarray, pos: np.ndarray, yaw: float, feet: np.ndarray,
                 targets: np.ndarray) -> dict[str, np.ndarray]:
        """``score_successors`` of targets [M, 4, 3] from a node's predicted state [22], base
        position [3] and yaw, feet [4, 3]; numpy outputs with leading M."""
        m = len(targets)
        pad = bucket(m)
        tg = np.concatenate([targets, np.repeat(targets[-1:], pad - m, 0)]) if pad > m else targets
        f32 = np.float32
        out = jax.device_get(self._fn(
            self.classifier, self.predictor, np.asarray(state, f32), np.asarray(pos, f32),
            f32(yaw), np.asarray(feet, f32), np.asarray(tg, f32)))
        return {k: v[:m] for k, v in out.items()}
