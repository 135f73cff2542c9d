"""``python -m mjxplan.train``: fits the feasibility classifier and the state predictor /
target-adjustment network on a collected dataset, writes Orbax checkpoints and a metrics report.

    python -m mjxplan.train --data data/jump --out runs/jump
    python -m mjxplan.train --data data/jump data/jump_level --networks predictor --out runs/p

Validation: the last ``--val-transitions`` rows of the dataset (whole environments' plans, as
rows are stored environment-major), or a separate ``--val-data`` directory. The default size is
the paper's 13 000 where the dataset has room for it, else the paper's share, 1/11 of the rows
(``default_val_transitions``: 130 000 train + 13 000 validation is 1/11). With several
``--data`` directories (one gait) the networks train on their union, and each gives the
share of the validation rows that its size is of the whole. Training: Optax Adam,
learning rate ``--lr`` decayed by ``--decay`` per epoch, mini-batches of ``--batch-size``, Gaussian
input noise of variance ``--noise-var`` on the normalised inputs; BCE on logits (classifier),
MSE on normalised outputs (predictor, successful transitions only, achieved contacts as input).
The report (``metrics.json``) has ROC AUC, accuracy, precision and recall at the pruning
threshold, and the predictor's error per output group.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from mjxplan import cli
from mjxplan import dataset
from mjxplan import networks


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Training hyper-parameters (the CLI is generated from these fields).

    Attributes:
      epochs: passes over the training rows.
      lr: Adam's learning rate.
      decay: exponential learning-rate decay per epoch.
      batch_size: rows per optimizer step (capped at the training rows).
      noise_var: variance of the Gaussian noise added to the classifier's inputs.
      seed: PRNG seed of initialisation, shuffling and noise.
      val_transitions: validation rows, the last of the data (None: ``default_val_transitions``
        of the rows).
      threshold: the classifier metrics' operating point on the feasibility score.
    """

    epochs: int = 60
    lr: float = 1e-3
    decay: float = 0.98
    batch_size: int = 512
    noise_var: float = 1e-4
    seed: int = 0
    val_transitions: int | None = None
    threshold: float = networks.FEASIBLE_THRESHOLD


#: The paper's validation set: 13 000 of 143 000 transitions (1/11 of the data).
PAPER_VAL_TRANSITIONS = 13000
VAL_FRACTION = 1 / 11


def default_val_transitions(rows: int) -> int:
    """The default validation size of a dataset of ``rows`` rows.

    The paper's 13 000 when the dataset is large enough to keep the paper's share (143 000
    rows or more), else that share, ``round(rows / 11)``; at least 1.
    """
    return max(1, min(PAPER_VAL_TRANSITIONS, round(rows * VAL_FRACTION)))


def roc_auc(labels: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve (Mann-Whitney statistic, ties counted half)."""
    labels = np.asarray(labels, bool)
    n_pos, n_neg = labels.sum(), (~labels).sum()
    if n_pos == 0 or n_neg == 0:
        return float("nan")
    order = np.argsort(scores, kind="mergesort")
    s = np.asarray(scores)[order]
    ranks = np.empty(len(s))
    i = 0
    while i < len(s):                                    # average ranks over ties
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[i:j + 1] = 0.5 * (i + j) + 1
        i = j + 1
    r = np.empty(len(s))
    r[order] = ranks
    return float((r[labels].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_curve(labels: np.ndarray, scores: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(false positive rate, true positive rate) over descending thresholds."""
    order = np.argsort(-np.asarray(scores))
    y = np.asarray(labels, bool)[order]
    tpr = np.concatenate([[0], np.cumsum(y) / max(y.sum(), 1)])
    fpr = np.concatenate([[0], np.cumsum(~y) / max((~y).sum(), 1)])
    return fpr, tpr


def calibration(labels: np.ndarray, probabilities: np.ndarray, bins: int = 10) -> dict[str, Any]:
    """Reliability of predicted success probabilities, in ``bins`` equal-width bins of [0, 1].

    Returns lists (JSON-ready) per non-empty bin: ``predicted`` (mean predicted probability),
    ``observed`` (fraction that succeeded), ``count``; and ``ece``, the expected calibration
    error (count-weighted mean of |observed - predicted|).
    """
    y = np.asarray(labels, bool)
    p = np.clip(np.asarray(probabilities, np.float64), 0.0, 1.0)
    which = np.minimum((p * bins).astype(int), bins - 1)
    count = np.bincount(which, minlength=bins)
    sum_p = np.bincount(which, weights=p, minlength=bins)
    sum_y = np.bincount(which, weights=y, minlength=bins)
    used = count > 0
    predicted, observed = sum_p[used] / count[used], sum_y[used] / count[used]
    ece = float((count[used] * np.abs(observed - predicted)).sum() / max(len(y), 1))
    return {"predicted": predicted.tolist(), "observed": observed.tolist(),
            "count": count[used].astype(int).tolist(), "ece": ece}


def _split(arrays: dict[str, np.ndarray], n_val: int, name: str = "the dataset"):
    n = len(arrays["label"])
    if not 0 < n_val < n:
        raise ValueError(f"{name}'s share of the validation rows, {n_val:,}, must be between 1 "
                         f"and {n - 1:,} (it has {n:,} rows, at least one to train on)")
    return ({k: v[:n - n_val] for k, v in arrays.items()},
            {k: v[n - n_val:] for k, v in arrays.items()})


def _concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def load_union(data) -> tuple[list[dict[str, np.ndarray]], list[dict[str, Any]]]:
    """The datasets of ``data`` (one directory or a list of them): arrays and manifests.

    Raises:
      ValueError: the datasets hold different gaits.
    """
    dirs = [data] if isinstance(data, (str, Path)) else list(data)
    loaded = [dataset.load(d) for d in dirs]
    gaits = {m.get("gait") for _, m in loaded}
    if len(gaits) > 1:
        names = ", ".join(sorted(map(str, gaits)))
        raise ValueError(f"the --data directories hold different gaits ({names}); train one "
                         "gait at a time")
    return [a for a, _ in loaded], [m for _, m in loaded]


def split_union(parts: list[dict[str, np.ndarray]], n_val: int | None, names=None):
    """Training and validation rows of several datasets: each gives the last rows of its
    share (its size over the total) of ``n_val`` (None: ``default_val_transitions`` of the
    total).

    Raises:
      ValueError: ``n_val`` leaves no rows to train on, or a dataset's share none.
    """
    sizes = [len(p["label"]) for p in parts]
    total = sum(sizes)
    if n_val is None:
        n_val = default_val_transitions(total)
    if total < 2:
        raise ValueError(f"the dataset has {total:,} rows; training needs at least 2 (one to "
                         "train on, one to validate)")
    if not 0 < n_val < total:
        # The rows are exactly the transitions collect reported (dataset.load keeps the
        # manifest's count); the bound is one less, so that one row is left to train on.
        raise ValueError(f"--val-transitions {n_val:,} must be between 1 and {total - 1:,}: "
                         f"the dataset has {total:,} rows and training needs at least one")
    shares = [round(n_val * n / total) for n in sizes]
    names = names or [f"dataset {i + 1}" for i in range(len(parts))]
    pairs = [_split(p, max(k, 1), str(d)) for p, k, d in zip(parts, shares, names)]
    return _concat([t for t, _ in pairs]), _concat([v for _, v in pairs])


def _predictor_xy(a: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Inputs and outputs (next state, residual) of the successful transitions.

    The input's target slot holds the achieved contacts' x, y with the *target's* height: on
    flat ground every achieved contact is at ground level while the targets carry heights, so
    feeding the achieved height would teach the network a slot that never varies, and at run
    time (desired contacts with their heights in that slot) its output was garbage (measured:
    1.7 cm predicted vs 0.26 cm true residual on the controller benchmark's plans).
    """
    ok = a["label"]
    x = a["features"][ok].copy()
    ach = a["achieved"][ok].reshape(-1, 4, 3).copy()
    ach[..., 2] = x[:, dataset.TARGETS].reshape(-1, 4, 3)[..., 2]
    x[:, dataset.TARGETS] = ach.reshape(-1, 12)
    residual = a["achieved"][ok] - a["features"][ok][:, dataset.TARGETS]
    return x, np.concatenate([a["next_state"][ok], residual], axis=1)


def _stats(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return x.mean(0).astype(np.float32), np.maximum(x.std(0), 1e-6).astype(np.float32)


def fit(kind: str, x: np.ndarray, y: np.ndarray, x_val: np.ndarray, y_val: np.ndarray,
        config: TrainConfig, on_epoch=None) -> tuple[networks.TrainedModel, dict[str, list]]:
    """Trains one network.

    Args:
      on_epoch: called as ``on_epoch(kind, epoch, epochs, stats)`` once before training
        (epoch 0, ``stats`` empty: the first epoch also compiles) and after every epoch
        (``stats``: the latest ``train_loss``, ``val_loss`` and, for the classifier,
        ``val_accuracy``); the CLI's progress bar.

    Returns:
      The model and its per-epoch history (the same keys as ``stats``, lists).
    """
    net_cfg = networks.default_network_config(kind)
    x_mean, x_std = _stats(x)
    if kind == "classifier":
        y_mean, y_std = np.zeros(1, np.float32), np.ones(1, np.float32)
        y = y.reshape(-1, 1).astype(np.float32)
        y_val = y_val.reshape(-1, 1).astype(np.float32)
    else:
        y_mean, y_std = _stats(y)
    mlp = networks.module(net_cfg)
    key_init, key_train = jax.random.split(jax.random.key(config.seed))
    params = networks.init_params(net_cfg, key_init, x.shape[1])
    n = len(x)
    batch_size = min(config.batch_size, n)     # a tiny dataset: one full batch per epoch
    steps = max(n // batch_size, 1)
    schedule = optax.exponential_decay(config.lr, transition_steps=steps,
                                       decay_rate=config.decay, staircase=True)
    opt = optax.adam(schedule)
    opt_state = opt.init(params)
    xn = jnp.asarray((x - x_mean) / x_std)
    yn = jnp.asarray((y - y_mean) / y_std)
    xv = jnp.asarray((x_val - x_mean) / x_std)
    yv = jnp.asarray((y_val - y_mean) / y_std)

    def loss_of(out, yb):
        if kind == "classifier":
            return optax.sigmoid_binary_cross_entropy(out, yb).mean()
        return jnp.mean((out - yb) ** 2)

    def loss_fn(p, xb, yb):
        return loss_of(mlp.apply({"params": p}, xb), yb)

    @jax.jit
    def epoch(params, opt_state, key):
        k_perm, k_noise = jax.random.split(key)
        perm = jax.random.permutation(k_perm, n)[:steps * batch_size]
        batches = perm.reshape(steps, batch_size)
        noise_keys = jax.random.split(k_noise, steps)

        def step(carry, inp):
            p, s = carry
            idx, k = inp
            xb = xn[idx] + jnp.sqrt(config.noise_var) * jax.random.normal(k, xn[idx].shape)
            loss, g = jax.value_and_grad(loss_fn)(p, xb, yn[idx])
            upd, s = opt.update(g, s, p)
            return (optax.apply_updates(p, upd), s), loss

        (params, opt_state), losses = jax.lax.scan(step, (params, opt_state),
                                                   (batches, noise_keys))
        out_val = mlp.apply({"params": params}, xv)
        stats = {"train_loss": losses.mean(), "val_loss": loss_of(out_val, yv)}
        if kind == "classifier":
            stats["val_accuracy"] = jnp.mean((out_val > 0) == (yv > 0.5))
        return params, opt_state, stats

    history: dict[str, list] = {}
    keys = jax.random.split(key_train, config.epochs)
    if on_epoch is not None:
        on_epoch(kind, 0, config.epochs, {})
    for e in range(config.epochs):
        params, opt_state, stats = epoch(params, opt_state, keys[e])
        stats = {k: float(v) for k, v in stats.items()}
        for k, v in stats.items():
            history.setdefault(k, []).append(v)
        if on_epoch is not None:
            on_epoch(kind, e + 1, config.epochs, stats)
    model = networks.TrainedModel(params=params, x_mean=jnp.asarray(x_mean),
                                  x_std=jnp.asarray(x_std), y_mean=jnp.asarray(y_mean),
                                  y_std=jnp.asarray(y_std), config=net_cfg)
    return model, history


def classifier_metrics(model: networks.TrainedModel, x: np.ndarray, y: np.ndarray,
                       threshold: float) -> dict[str, float]:
    logits = np.asarray(jax.jit(model.apply_raw)(jnp.asarray(x)))[:, 0]
    y = np.asarray(y, bool)
    pred = logits > 0
    keep = np.asarray(networks.feasibility(jnp.asarray(logits))) >= threshold
    tp = (keep & y).sum()
    return {"roc_auc": roc_auc(y, logits), "accuracy": float((pred == y).mean()),
            # the classifier's success probability sigmoid(logit), not the paper's tempered
            # score sigmoid(logit / 5) that pruning thresholds
            "calibration": calibration(y, 1.0 / (1.0 + np.exp(-logits.astype(np.float64)))),
            "roc": roc_points(y, logits),
            "threshold": threshold,
            "precision_at_threshold": float(tp / max(keep.sum(), 1)),
            "recall_at_threshold": float(tp / max(y.sum(), 1)),
            "positive_fraction": float(y.mean()), "n": int(len(y))}


def roc_points(labels: np.ndarray, scores: np.ndarray,
               points: int = 201) -> dict[str, list[float]]:
    """``roc_curve`` at ``points`` evenly spaced ranks (JSON-ready, for plots)."""
    fpr, tpr = roc_curve(labels, scores)
    pick = np.unique(np.linspace(0, len(fpr) - 1, points).round().astype(int))
    return {"fpr": fpr[pick].tolist(), "tpr": tpr[pick].tolist()}


GROUPS = {"orientation (quat)": dataset.QUAT, "joints (rad)": dataset.JOINTS,
          "linear velocity (m/s)": dataset.LINVEL, "angular velocity (rad/s)": dataset.ANGVEL,
          "residual (cm)": dataset.RESIDUAL}


def predictor_metrics(model: networks.TrainedModel, x: np.ndarray,
                      y: np.ndarray) -> dict[str, float]:
    out = np.asarray(jax.jit(model.apply_raw)(jnp.asarray(x)))
    err = np.abs(out - y)
    res = {f"mae {g}": float(err[:, s].mean() * (100 if "cm" in g else 1))
           for g, s in GROUPS.items()}
    r_true = y[:, dataset.RESIDUAL].reshape(-1, 4, 3)[..., :2]
    r_pred = out[:, dataset.RESIDUAL].reshape(-1, 4, 3)[..., :2]
    res["residual horizontal norm cm (data)"] = float(np.linalg.norm(r_true, axis=-1).mean() * 100)
    res["residual horizontal error cm (after prediction)"] = float(
        np.linalg.norm(r_true - r_pred, axis=-1).mean() * 100)
    res["n"] = int(len(x))
    return res


def train(data, out: str | Path, config: TrainConfig = TrainConfig(),
          val_data: str | Path | None = None, kinds=networks.KINDS,
          on_epoch=None) -> dict[str, Any]:
    """Trains the networks on ``data`` (a dataset directory or a list of them, one gait),
    writes ``out/{classifier,predictor}`` and ``out/metrics.json``; returns the metrics.

    Args:
      on_epoch: per-epoch callback, see ``fit`` (library code never prints).

    Raises:
      ValueError: the validation size does not fit the data (one-line message).
    """
    parts, manifests = load_union(data)
    manifest = manifests[0]
    data_names = [str(data)] if isinstance(data, (str, Path)) else [str(d) for d in data]
    if val_data is not None:
        tr, va = _concat(parts), dataset.load(val_data)[0]
    else:
        tr, va = split_union(parts, config.val_transitions, data_names)
        # Record the size used, not None: checkpoints and metrics.json describe the run.
        config = dataclasses.replace(config, val_transitions=int(len(va["label"])))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metrics: dict[str, Any] = {"data": ", ".join(data_names), "gait": manifest.get("gait"),
                               # datasets made before plants existed ran on the ideal plant
                               "plant": sorted({m.get("plant", "ideal") for m in manifests}),
                               "train_transitions": int(len(tr["label"])),
                               "val_transitions": int(len(va["label"])),
                               "config": dataclasses.asdict(config)}
    described = [{k: m.get(k) for k in ("gait", "transitions", "seed", "plans", "plant")}
                 for m in manifests]
    extra = {"gait": manifest.get("gait"), "train_config": dataclasses.asdict(config),
             "dataset": described[0] if len(described) == 1 else described}
    histories = {}
    for kind in kinds:
        t0 = time.perf_counter()
        if kind == "classifier":
            model, hist = fit(kind, tr["features"], tr["label"], va["features"], va["label"],
                              config, on_epoch)
            m = classifier_metrics(model, va["features"], va["label"], config.threshold)
            m["train"] = classifier_metrics(model, tr["features"], tr["label"], config.threshold)
        else:
            x, y = _predictor_xy(tr)
            xv, yv = _predictor_xy(va)
            model, hist = fit(kind, x, y, xv, yv, config, on_epoch)
            model = model.replace(config=dataclasses.replace(
                model.config, height_range=networks.height_range(described)))
            m = predictor_metrics(model, xv, yv)
        m["train_seconds"] = time.perf_counter() - t0
        metrics[kind] = m
        histories[kind] = hist
        networks.save(out / kind, model, extra)
    metrics["history"] = histories
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1) + "\n")
    return metrics


def plots(out: str | Path) -> list[Path]:
    """Loss curves, the classifier's validation ROC curve and its calibration (predicted
    against observed success) as PNGs, all drawn from ``out/metrics.json`` (no data needed,
    so networks trained elsewhere plot here; needs the viz extra)."""
    from mjxplan import viz
    out = Path(out)
    metrics = json.loads((out / "metrics.json").read_text())
    paths = [viz.loss_png(out / "loss.png", metrics["history"])]
    c = metrics.get("classifier", {})
    if "roc" in c:
        paths.append(viz.roc_png(out / "roc.png", np.asarray(c["roc"]["fpr"]),
                                 np.asarray(c["roc"]["tpr"]), c["roc_auc"]))
    if "calibration" in c:
        paths.append(viz.calibration_png(out / "calibration.png", c["calibration"]))
    return paths


def parser() -> argparse.ArgumentParser:
    p = cli.Parser(prog="python -m mjxplan.train",
                                description="Train the feasibility classifier and the state "
                                            "predictor / target-adjustment network.")
    p.add_argument("--data", required=True, nargs="+",
                   help="dataset directory (python -m mjxplan.collect); several: their union")
    p.add_argument("--val-data", help="separate validation dataset (default: the last "
                                      "--val-transitions rows of --data)")
    p.add_argument("--out", required=True, help="output directory for checkpoints and metrics")
    p.add_argument("--networks", default="classifier,predictor",
                   help="which networks to train (default %(default)s)")
    cli.add_config_arguments(p, TrainConfig, helps={
        "val_transitions": f"Default: {PAPER_VAL_TRANSITIONS:,}, or 1/11 of the rows for datasets "
                           f"under {round(PAPER_VAL_TRANSITIONS / VAL_FRACTION):,}."})
    p.add_argument("--plots", action="store_true", help="loss and ROC PNGs (viz extra)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


class _ProgressBars:
    """``fit``'s per-epoch callback for the CLI: one tqdm bar per network (as collect's), its
    postfix the latest losses and validation accuracy."""

    def __init__(self):
        self.bars = {}

    def __call__(self, kind: str, epoch: int, epochs: int, stats: dict[str, float]) -> None:
        if kind not in self.bars:
            from tqdm import tqdm
            self.bars[kind] = tqdm(total=epochs, unit="epoch", desc=f"train {kind}",
                                   file=sys.stderr)
        bar = self.bars[kind]
        if not stats:                            # epoch 0: the bar shows while compiling
            return
        postfix = {"train": f"{stats['train_loss']:.4f}", "val": f"{stats['val_loss']:.4f}"}
        if "val_accuracy" in stats:
            postfix["val acc"] = f"{stats['val_accuracy']:.3f}"
        bar.set_postfix(postfix, refresh=False)
        bar.update(1)
        if epoch == epochs:
            self.close(kind)

    def close(self, kind: str | None = None) -> None:
        for k in [kind] if kind else list(self.bars):
            if k in self.bars:
                self.bars.pop(k).close()


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    config = cli.config_from_args(TrainConfig, args)
    kinds = tuple(k.strip() for k in args.networks.split(",") if k.strip())
    bad = [k for k in kinds if k not in networks.KINDS]
    if bad or not kinds:
        print(f"error: unknown network(s) {', '.join(bad) or '(none)'}; expected "
              f"{', '.join(networks.KINDS)}", file=sys.stderr)
        return 2
    if config.epochs <= 0 or config.batch_size <= 0 or config.lr <= 0:
        print("error: --epochs, --batch-size and --lr must be positive", file=sys.stderr)
        return 2
    bars = None if args.no_progress else _ProgressBars()
    try:
        m = train(args.data, args.out, config, args.val_data, kinds, on_epoch=bars)
        if args.plots:
            for p in plots(args.out):
                print(f"wrote {p}")
    except (dataset.DatasetError, networks.CheckpointError, ValueError) as e:
        if bars is not None:
            bars.close()                         # the error line after the bar, not inside it
        print(f"error: {e}", file=sys.stderr)
        return 2
    finally:
        if bars is not None:
            bars.close()
    print(f"trained on {m['train_transitions']:,} transitions, validated on "
          f"{m['val_transitions']:,} ({m['gait']}); checkpoints in {args.out}")
    if "classifier" in m:
        c = m["classifier"]
        print(f"  classifier: ROC AUC {c['roc_auc']:.3f}  accuracy {c['accuracy']:.3f}  "
              f"precision/recall at p>={c['threshold']}: {c['precision_at_threshold']:.3f} / "
              f"{c['recall_at_threshold']:.3f}  calibration error {c['calibration']['ece']:.3f}")
    if "predictor" in m:
        p = m["predictor"]
        for g in GROUPS:
            print(f"  predictor MAE {g}: {p['mae ' + g]:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
