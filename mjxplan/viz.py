"""Static PNG figures for benchmark results and rollouts (needs the ``viz`` extra: matplotlib).

- ``envelope_png``: per gait, heatmaps of transition success rate (%) and mean contact error
  (cm) over a grid of forward x lateral step lengths.
- ``sweep_png``: search metrics against stone side, one panel per metric, a line per method
  and gait (the stone-size experiment).
- ``rollout_topdown_png``: a top-down view of one rollout (``rollout.Transitions``): start
  feet, plan targets, achieved contacts, the base path and the failed transitions.

matplotlib is imported lazily, so ``import mjxplan.viz`` works without it; the functions raise
an ``ImportError`` naming the install command if it is missing. Figures are drawn on
matplotlib's non-interactive Agg canvas without pyplot, so they never open a window, never
touch the global backend of an interactive session, and are not kept in pyplot's figure
registry. Nothing here prints.

Shape legend: ``F`` forward steps, ``L`` lateral steps, ``T`` transitions, ``B`` batch,
``4`` legs (FL, FR, RL, RR), ``3`` xyz (world, metres).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

#: Leg order, as ``mjxplan.robot.LEGS`` (not imported here, to keep this module free of
#: MuJoCo/JAX imports).
_LEGS: tuple[str, ...] = ("FL", "FR", "RL", "RR")
#: One colour per leg (matplotlib's tab10 blue, orange, green, purple).
_LEG_COLOURS: tuple[str, ...] = ("tab:blue", "tab:orange", "tab:green", "tab:purple")
_DPI = 120


def _new_figure(figsize: tuple[float, float]) -> Any:
    """A ``matplotlib.figure.Figure`` on an Agg canvas (raises a clear ImportError)."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:
        raise ImportError('mjxplan.viz needs matplotlib: pip install -e ".[viz]"') from e
    fig = Figure(figsize=figsize, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig: Any, path: str | os.PathLike) -> Path:
    """Saves ``fig`` as a PNG at ``path`` (creating parent directories) and closes it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.savefig(path, dpi=_DPI, format="png")
    finally:
        fig.clear()  # drop the artists; the figure is not in pyplot's registry
    return path


def _heatmap(fig: Any, ax: Any, values: np.ndarray, forward: np.ndarray, lateral: np.ndarray,
             *, title: str, cmap: str, vmin: float, vmax: float, fmt: str,
             unit: str) -> None:
    """Draws ``values`` [F, L] as annotated cells (x: lateral, y: forward) with a colorbar."""
    import matplotlib

    colormap = matplotlib.colormaps[cmap].with_extremes(bad="lightgrey")
    norm = matplotlib.colors.Normalize(vmin=vmin, vmax=vmax)
    image = ax.imshow(np.ma.masked_invalid(values), origin="lower", aspect="auto",
                      cmap=colormap, norm=norm, interpolation="nearest")
    for (i, j), v in np.ndenumerate(values):
        if np.isfinite(v):
            r, g, b, _ = colormap(norm(v))
            colour = "black" if 0.299 * r + 0.587 * g + 0.114 * b > 0.5 else "white"
            label = format(v, fmt)
        else:
            colour, label = "dimgrey", "–"
        ax.text(j, i, label, ha="center", va="center", fontsize=8, color=colour)
    ax.set_xticks(range(len(lateral)), [f"{x:.2f}" for x in lateral])
    ax.set_yticks(range(len(forward)), [f"{x:.2f}" for x in forward])
    ax.set_xlabel("lateral step (m)")
    ax.set_ylabel("forward step (m)")
    ax.set_title(title)
    fig.colorbar(image, ax=ax, label=unit)


def envelope_png(path: str | os.PathLike, forward: np.ndarray, lateral: np.ndarray,
                 grids: Mapping[str, tuple[np.ndarray, np.ndarray]]) -> Path:
    """Saves the stepping envelope of each gait as a PNG: success rate and contact error.

    One row per gait with two heatmaps, x axis = lateral step, y axis = forward step, every
    cell annotated with its value; cells with a NaN error (no success) are grey and show "–".

    Args:
      path: where to write the PNG (parent directories are created).
      forward: [F] forward step lengths (m).
      lateral: [L] lateral step lengths (m).
      grids: gait name -> ``(rate, mean_err)``: ``rate`` [F, L] transition success rate in
        [0, 1], ``mean_err`` [F, L] mean contact error (cm), NaN where nothing succeeded.

    Returns:
      The path written.

    Raises:
      ImportError: matplotlib is not installed.
      ValueError: ``grids`` is empty or a grid's shape is not [F, L].
    """
    forward, lateral = np.asarray(forward, float), np.asarray(lateral, float)
    shape = (len(forward), len(lateral))
    if not grids:
        raise ValueError("envelope_png: grids is empty")
    arrays = {}
    for gait, (rate, err) in grids.items():
        rate, err = np.asarray(rate, float), np.asarray(err, float)
        if rate.shape != shape or err.shape != shape:
            raise ValueError(f"envelope_png: {gait}: rate {rate.shape} and mean_err "
                             f"{err.shape} must both be [len(forward), len(lateral)] = {shape}")
        arrays[gait] = (rate, err)

    cell = 0.55  # inches per grid cell
    width = 2 * (1.8 + cell * len(lateral))
    height = len(arrays) * (1.2 + cell * len(forward))
    fig = _new_figure((max(width, 8.0), max(height, 3.0)))
    axes = fig.subplots(len(arrays), 2, squeeze=False)
    for (gait, (rate, err)), (ax_rate, ax_err) in zip(arrays.items(), axes):
        _heatmap(fig, ax_rate, 100.0 * rate, forward, lateral,
                 title=f"{gait}: transition success %", cmap="RdYlGn",
                 vmin=0.0, vmax=100.0, fmt=".0f", unit="success (%)")
        finite = err[np.isfinite(err)]
        _heatmap(fig, ax_err, err, forward, lateral,
                 title=f"{gait}: mean contact error (cm)", cmap="viridis",
                 vmin=0.0, vmax=float(finite.max()) if finite.size and finite.max() > 0 else 1.0,
                 fmt=".1f", unit="contact error (cm)")
    return _save(fig, path)


def _select(x: Any, index: int | None) -> np.ndarray:
    """``x`` as a numpy array, batch element ``index`` if ``index`` is not None."""
    x = np.asarray(x)
    return x if index is None else x[index]


def rollout_topdown_png(path: str | os.PathLike, transitions: Any, title: str = "",
                        index: int = 0) -> Path:
    """Saves a top-down view (x forward, y left, equal aspect) of one rollout as a PNG.

    Drawn: the start feet (``feet_before[0]``) as grey squares; the targets as hollow circles
    and the achieved contacts as filled dots in a per-leg colour, joined by a thin line; the
    base path (``state_before.pos`` then the final ``state_after.pos``) as a black line; a red
    "x" on the targets of failed transitions. The title gets the success count and the mean
    horizontal contact error over the successful transitions appended.

    Args:
      path: where to write the PNG (parent directories are created).
      transitions: a ``rollout.Transitions`` (or anything with the same fields) with arrays
        ``targets``, ``achieved``, ``feet_before`` [T, 4, 3], ``success`` [T] and
        ``state_before.pos``, ``state_after.pos`` [T, 3]; optionally with a leading batch
        dim [B, ...] (detected from ``targets.ndim == 4``).
      title: figure title prefix.
      index: the batch element to draw when ``transitions`` is batched.

    Returns:
      The path written.

    Raises:
      ImportError: matplotlib is not installed.
    """
    batched = np.ndim(transitions.targets) == 4
    pick = index if batched else None
    targets = _select(transitions.targets, pick)              # [T, 4, 3]
    achieved = _select(transitions.achieved, pick)            # [T, 4, 3]
    feet_before = _select(transitions.feet_before, pick)      # [T, 4, 3]
    success = _select(transitions.success, pick).astype(bool)  # [T]
    base = np.concatenate([_select(transitions.state_before.pos, pick)[:, :2],
                           _select(transitions.state_after.pos, pick)[-1:, :2]])  # [T + 1, 2]

    n_ok, n = int(success.sum()), len(success)
    err_cm = 100.0 * np.linalg.norm(targets[success, :, :2] - achieved[success, :, :2], axis=-1)
    err_text = f"{np.nanmean(err_cm):.2f} cm" if np.isfinite(err_cm).any() else "n/a"
    summary = f"success {n_ok}/{n} transitions, mean contact error {err_text}"

    from matplotlib.collections import LineCollection

    fig = _new_figure((9.0, 6.0))
    ax = fig.subplots()
    ax.scatter(*feet_before[0, :, :2].T, marker="s", s=60, color="grey", zorder=3,
               label="start feet")
    for leg, (name, colour) in enumerate(zip(_LEGS, _LEG_COLOURS)):
        tgt, ach = targets[:, leg, :2], achieved[:, leg, :2]
        ax.add_collection(LineCollection(np.stack([tgt, ach], axis=1), colors=colour,
                                         linewidths=0.8, alpha=0.7, zorder=2))
        ax.scatter(*tgt.T, s=50, facecolors="none", edgecolors=colour, linewidths=1.3,
                   zorder=3, label=name)
        ax.scatter(*ach.T, s=14, color=colour, zorder=4)
    ax.plot(*base.T, color="black", marker="o", markersize=3, linewidth=1.2, zorder=5,
            label="base path")
    if not success.all():
        ax.scatter(*targets[~success, :, :2].reshape(-1, 2).T, marker="x", s=70,
                   color="red", linewidths=1.5, zorder=6, label="failed transition")
    # Style key for the marker kinds (the per-leg entries above carry the colours).
    ax.scatter([], [], s=50, facecolors="none", edgecolors="black", label="target (hollow)")
    ax.scatter([], [], s=14, color="black", label="achieved (filled)")

    ax.set_aspect("equal", adjustable="datalim")
    ax.autoscale_view()
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=8, frameon=False)
    ax.set_title(f"{title} — {summary}" if title else summary, fontsize=10)
    return _save(fig, path)


def loss_png(path: str | os.PathLike, histories: Mapping[str, Mapping[str, list]]) -> Path:
    """Training and validation loss per epoch, one panel per network."""
    fig = _new_figure((4.2 * max(len(histories), 1), 3.2))
    axes = fig.subplots(1, max(len(histories), 1), squeeze=False)[0]
    for ax, (name, h) in zip(axes, histories.items()):
        ax.plot(np.arange(1, len(h["train_loss"]) + 1), h["train_loss"], label="train")
        ax.plot(np.arange(1, len(h["val_loss"]) + 1), h["val_loss"], label="validation")
        ax.set_yscale("log")
        ax.set_xlabel("epoch")
        ax.set_ylabel("BCE" if name == "classifier" else "MSE (normalised)")
        ax.set_title(name)
        ax.legend()
    return _save(fig, path)


def roc_png(path: str | os.PathLike, fpr: np.ndarray, tpr: np.ndarray, auc: float) -> Path:
    """The classifier's ROC curve on the validation set."""
    fig = _new_figure((3.6, 3.4))
    ax = fig.subplots()
    ax.plot(fpr, tpr, label=f"AUC {auc:.3f}")
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.set_xlabel("false positive rate")
    ax.set_ylabel("true positive rate")
    ax.set_title("feasibility classifier (validation)")
    ax.legend(loc="lower right")
    return _save(fig, path)


def calibration_png(path: str | os.PathLike, calibration: Mapping[str, Any]) -> Path:
    """The classifier's reliability diagram: observed against predicted success per bin
    (``train.calibration``), marker area by count, with the expected calibration error."""
    fig = _new_figure((3.6, 3.4))
    ax = fig.subplots()
    count = np.asarray(calibration["count"], float)
    ax.plot([0, 1], [0, 1], "k:", lw=0.8)
    ax.plot(calibration["predicted"], calibration["observed"], "-", lw=1)
    ax.scatter(calibration["predicted"], calibration["observed"],
               s=10 + 200 * count / max(count.max(), 1), zorder=3,
               label=f"ECE {calibration['ece']:.3f}")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_xlabel("predicted success probability sigmoid(logit)")
    ax.set_ylabel("observed success fraction")
    ax.set_title("feasibility classifier (validation)")
    ax.legend(loc="lower right")
    return _save(fig, path)


def terrain_png(path: str | os.PathLike, terrain: Any, plan: np.ndarray | None = None,
                achieved: np.ndarray | None = None, success: bool | None = None,
                title: str = "") -> Path:
    """Top-down picture of a stepping-stone terrain with an optional plan.

    Args:
      terrain: ``terrain.Terrain`` (one).
      plan: [T, 4, 3] targets per foot (world), drawn as numbered markers per leg.
      achieved: [T, 4, 3] achieved contacts, drawn as crosses.
      success: marks the plan as verified (green title) or rejected (red).
    """
    from matplotlib.patches import Rectangle
    c = np.asarray(terrain.centers)
    s = np.asarray(terrain.sides)
    present = np.asarray(terrain.present)
    start, goal = set(np.asarray(terrain.start).tolist()), set(np.asarray(terrain.goal).tolist())
    fig = _new_figure((7.0, 4.6))
    ax = fig.subplots()
    z = c[:, 2]
    zr = max(float(np.abs(z[present]).max()), 1e-3) if present.any() else 1.0
    for i in range(len(c)):
        if not present[i]:
            continue
        shade = 0.55 + 0.25 * z[i] / zr
        edge = "tab:green" if i in goal else ("tab:blue" if i in start else "0.3")
        ax.add_patch(Rectangle((c[i, 0] - s[i] / 2, c[i, 1] - s[i] / 2), s[i], s[i],
                               facecolor=str(np.clip(shade, 0.2, 0.9)), edgecolor=edge,
                               lw=2.0 if i in start | goal else 0.6))
        ax.text(c[i, 0], c[i, 1], str(i), ha="center", va="center", fontsize=6, color="0.15")
    if plan is not None:
        plan = np.asarray(plan)
        for j, (leg, col) in enumerate(zip(_LEGS, _LEG_COLOURS)):
            ax.plot(plan[:, j, 0], plan[:, j, 1], "o-", color=col, ms=4, lw=1, label=leg)
            if achieved is not None:
                a = np.asarray(achieved)
                ax.plot(a[:, j, 0], a[:, j, 1], "x", color=col, ms=6)
    ax.set_aspect("equal")
    pad = 0.08
    ax.set_xlim(c[present, 0].min() - pad, c[present, 0].max() + pad)
    ax.set_ylim(c[present, 1].min() - pad, c[present, 1].max() + pad)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if plan is not None:
        ax.legend(loc="upper left", fontsize=7, ncol=4)
    verdict = "" if success is None else (" - verified" if success else " - rejected")
    ax.set_title(title + verdict, color={None: "black", True: "tab:green",
                                         False: "tab:red"}[success])
    return _save(fig, path)


_METHOD_COLOURS = {"kin": "tab:gray", "kin+adjust": "tab:orange", "dyn": "tab:blue",
                   "dyn+adjust": "tab:green", "ppo": "tab:red"}


def sweep_png(path: str | os.PathLike, curves: Mapping[tuple[str, str], Mapping[str, Any]],
              metrics: Mapping[str, str], reference: Mapping[str, Mapping[str, Any]] | None = None,
              title: str = "") -> Path:
    """Search metrics against stone side: one panel per metric, a line per (gait, method).

    Args:
      curves: (gait, method) -> {"side_cm": [N], metric: [N] for each metric}; the method picks
        the colour ("kin", "kin+adjust", "dyn", "dyn+adjust", "ppo": the RL policy), the gait
        the line style (jump solid, trot dashed); NaN values are not drawn.
      metrics: metric key -> axis label, in panel order.
      reference: label -> {"side_cm": [M], metric: [M]}, drawn as black markers (for example
        published numbers).
    """
    fig = _new_figure((3.3 * len(metrics), 3.4))
    axes = fig.subplots(1, len(metrics), squeeze=False)[0]
    styles = {"jump": "-", "trot": "--"}
    for ax, (key, label) in zip(axes, metrics.items()):
        for (gait, method), c in curves.items():
            ax.plot(c["side_cm"], c[key], styles.get(gait, ":"), marker="o", ms=3,
                    color=_METHOD_COLOURS.get(method, "black"), label=f"{gait} {method}")
        for k, (name, ref) in enumerate((reference or {}).items()):
            if key in ref:
                ax.plot(ref["side_cm"], ref[key], "k" + "*^sv"[k % 4], ms=8, ls="none",
                        label=name)
        ax.set_xlabel("stone side (cm)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=7, frameon=False,
                   handlelength=4)     # long enough to show the trot's dashes
    if title:
        fig.suptitle(title, fontsize=10)
    return _save(fig, path)


def learning_curve_png(path: str | os.PathLike, doc: Mapping[str, Any]) -> Path:
    """A PPO run's learning curve (``mjxplan.rl.train``'s ``metrics.json`` document ``doc``):
    mean episode return, mean episode length (actions) and the success and failure rates
    (episodes ended: a success, a failure, else a time-out) against environment steps, a
    dashed line where each curriculum stage after the first began.

    Raises:
      ImportError: matplotlib is not installed.
    """
    rows = [r for r in doc["curve"] if r["episodes"]]
    fig = _new_figure((12, 3.2))
    x = [r["env_steps"] for r in rows]
    panels = ((("mean_return", 1, None),), (("mean_length", 1, None),),
              (("success_rate", 100, "success"), ("failure_rate", 100, "failure")))
    labels = ("mean episode return", "mean episode length (actions)", "episodes ended (%)")
    for ax, lines, label in zip(fig.subplots(1, 3), panels, labels):
        for key, scale, name in lines:          # a chunk without the value: a gap
            ax.plot(x, [np.nan if r.get(key) is None else scale * r[key] for r in rows],
                    marker=".", label=name)
        if any(name for _, _, name in lines):
            ax.legend(fontsize=7)
        ax.set(xlabel="environment steps", ylabel=label)
        for s in doc["stages"][1:]:
            ax.axvline(s["from_env_steps"], color="0.6", lw=0.8, ls="--")
    fig.suptitle(f"PPO stepping stones ({doc['machine']})", fontsize=8)
    return _save(fig, path)
