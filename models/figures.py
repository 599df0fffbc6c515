"""The figures of ``nirc reproduce`` (matplotlib, no pyplot state): drawn from the results of
``models.experiments``, written atomically as PNG."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from models.experiments import DATASETS, ROWS
from nirc.atomic import atomic_write
from nirc.encoding import ENCODINGS

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure


def _save_png(fig: Figure, path: Path) -> None:
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110, bbox_inches="tight"))


def _figure(w: float, h: float) -> tuple[Figure, Axes]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))  # a bare Figure renders with Agg; pyplot's global state stays untouched
    return fig, fig.subplots()


def plot_accuracy(title: str, joints: list[str], rows: dict[str, dict], path: Path) -> None:
    """Grouped bars (paper Figs. 6, 7): one group per joint plus the mean, one bar per model; log scale."""
    names = [k for k in ROWS if "nmse_mean" in rows[k]]
    groups = [*joints, "mean"]
    fig, ax = _figure(max(9.0, 1.3 * len(groups)), 4.8)
    width = 0.85 / max(1, len(names))
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    x = np.arange(len(groups))
    for i, n in enumerate(names):
        vals = [*rows[n]["nmse"], rows[n]["nmse_mean"]]
        # one colour per model across all figures; the LSM bars outlined
        ax.bar(
            x - 0.425 + (i + 0.5) * width,
            np.maximum(vals, 1e-12),
            width,
            label=n,
            color=cmap(ROWS.index(n)),
            edgecolor="black" if n.startswith("LSM") else "none",
            linewidth=0.6,
        )
    ax.set_yscale("log")  # nMSE spans orders of magnitude between persistence and state-only models
    ax.set_xticks(x, groups, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("test nMSE (log)")
    ax.set_title(f"Accuracy: {title}")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _save_png(fig, path)


def plot_summary(accuracy: dict[str, dict], path: Path) -> None:
    """Mean nMSE of every model on every available dataset (one group per dataset)."""
    keys = [k for k in accuracy if "rows" in accuracy[k]]
    fig, ax = _figure(max(8.0, 2.6 * len(keys)), 4.6)
    width = 0.85 / len(ROWS)
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    x = np.arange(len(keys))
    for i, n in enumerate(ROWS):
        vals = [accuracy[k]["rows"][n].get("nmse_mean", np.nan) for k in keys]
        ax.bar(x - 0.425 + (i + 0.5) * width, vals, width, label=n, color=cmap(i))
    ax.set_yscale("log")
    ax.set_xticks(x, [DATASETS[k][0] for k in keys], fontsize=8)
    ax.set_ylabel("mean test nMSE (log)")
    ax.set_title("Mean test nMSE per dataset (missing bar: not available)")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=1, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    _save_png(fig, path)


def plot_encoding(enc: dict[str, dict], path: Path) -> None:
    """LSM test nMSE per encoding (paper Table II), with and without the previous torque."""
    groups = [(p, sfx) for p in enc for sfx in ("prev torque", "no prev torque")]
    fig, ax = _figure(max(7.0, 1.8 * len(groups)), 4.2)
    width = 0.8 / len(ENCODINGS)
    x = np.arange(len(groups))
    for i, e in enumerate(ENCODINGS):
        vals = [enc[p][e][sfx].get("nmse_mean", np.nan) for p, sfx in groups]
        ax.bar(x - 0.4 + (i + 0.5) * width, vals, width, label=e)
    ax.set_yscale("log")
    ax.set_xticks(x, [f"{DATASETS[p][0]}\n{sfx}" for p, sfx in groups], fontsize=8)
    ax.set_ylabel("LSM test nMSE (log)")
    ax.set_title("Spike encoding")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend()
    _save_png(fig, path)


def plot_pso(pso: dict, path: Path) -> None:
    """Best validation nMSE so far per iteration, one line per particle count (paper Fig. 9)."""
    fig, ax = _figure(6.4, 4.2)
    for r in pso["runs"]:
        it = np.arange(1, len(r["best_so_far"]) + 1)
        ax.plot(it, r["best_so_far"], marker="o", label=f"{r['particles']} particles")
    ax.set_xlabel("PSO iteration")
    ax.set_ylabel("best validation nMSE so far")
    ax.set_title(f"PSO search of the liquid ({DATASETS[pso['dataset']][0]})")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(alpha=0.3)
    ax.legend()
    _save_png(fig, path)


def plot_learning_curve(curves: list[dict], path: Path) -> None:
    """Test nMSE against training samples without torque input: the LSM, the MLP on x, and the
    nominal RNEA (flat), one panel per dataset."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.6 * max(1, len(curves)), 4.2))
    axes = np.atleast_1d(fig.subplots(1, max(1, len(curves))))
    for ax, c in zip(axes, curves, strict=False):
        n = np.asarray(c["sizes"], dtype=float)
        for key, label, style in (("lsm", "LSM (no torque input)", "o-"), ("mlp", "MLP on x", "s--")):
            y = np.array([np.nan if v is None else v for v in c[key]], dtype=float)
            ax.plot(n, y, style, label=label)
        if c.get("rnea") is not None:
            ax.axhline(c["rnea"], color="k", lw=1, ls=":", label="nominal RNEA")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("training samples")
        ax.set_ylabel("test nMSE (mean over joints)")
        ax.set_title(f"Learning curve ({DATASETS[c['dataset']][0]})")
        ax.grid(which="both", alpha=0.3)
        ax.legend()
    _save_png(fig, path)


def plot_front(fronts: dict[str, dict[str, dict]], path: Path) -> None:
    """Accuracy–energy front per plant: test nMSE against energy per control step (log–log), one
    marker per model family (``models.experiments.accuracy_energy_front``)."""
    fig, axes = _figure(5.5 * max(1, len(fronts)), 4.2)
    axes = np.atleast_1d(axes) if len(fronts) <= 1 else None
    if axes is None:
        fig.clear()
        axes = fig.subplots(1, len(fronts))
    style = {"lsm": ("s", "tab:blue"), "snn": ("o", "tab:red"), "mlp": ("^", "tab:green")}
    for ax, (plant, pts) in zip(np.atleast_1d(axes), fronts.items(), strict=False):
        for label, p in pts.items():
            if "nmse_mean" not in p:
                continue
            m, c = style.get(p["family"], ("x", "gray"))
            ax.scatter(max(p["j_per_step"], 1e-15), p["nmse_mean"], marker=m, color=c)
            ax.annotate(label, (max(p["j_per_step"], 1e-15), p["nmse_mean"]), fontsize=6)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("energy per control step (J, log)")
        ax.set_ylabel("test nMSE, no torque input (log)")
        ax.set_title(f"accuracy–energy front: {plant}")
        ax.grid(which="both", alpha=0.3)
    _save_png(fig, path)
