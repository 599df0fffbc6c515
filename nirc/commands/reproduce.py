"""`nirc reproduce`: the paper's experiments as ``DIR/report.md`` + PNG figures + ``DIR/results.json``.

1. Accuracy comparison (paper Figs. 6, 7): the LSM with and without the previous-torque input,
   MLP, PC-ESN and LSTM baselines with and without it, persistence, linear extrapolation and the
   nominal rigid-body model, per joint and mean test nMSE, on simulated iCub and Baxter and on the
   real recordings (real Baxter, SARCOS) kept in ``nirc.dataset.shared_datasets_dir()``.
2. Encoding table (paper Table II): delta vs direct vs rate, LSM test nMSE, simulated plants.
3. PSO curve (paper Fig. 9): best validation nMSE per iteration for several particle counts.

Every number in the report is measured in this run; the verdicts (does the LSM beat the best
trivial baseline, which model is best) are computed from them. ``--quick`` shrinks everything
(datasets, liquids, epochs, swarm) to finish in a few minutes; the default uses the plants'
default dataset sizes and the training defaults, and takes long. Front-door code: it sees every
package, importing them inside the functions so that ``nirc --help`` stays instant.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from nirc.atomic import atomic_write, atomic_write_text
from nirc.dataset import BAXTER_MAT, SARCOS_MAT, Dataset, load_dataset, shared_datasets_dir
from nirc.errors import NircError
from nirc.jsonutil import plain

if TYPE_CHECKING:  # the packages above the core are imported inside the commands (fast `nirc --help`)
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

    from models.lsm import TrainConfig

SIM_PLANTS = ("icub", "baxter")
ENCODINGS = ("delta", "direct", "rate")

# Row names of the accuracy table, in display order. The tests look for exactly these names.
LSM_PREV = "LSM (prev torque)"
LSM_NOPREV = "LSM (no prev torque)"
ROWS = (
    LSM_PREV,
    LSM_NOPREV,
    "MLP (prev torque)",
    "MLP (no prev torque)",
    "PC-ESN (prev torque)",
    "PC-ESN (no prev torque)",
    "LSTM (prev torque)",
    "LSTM (no prev torque)",
    "persistence",
    "extrapolation",
    "nominal RNEA",
)
TRIVIAL = ("persistence", "extrapolation")

DATASETS = {  # key -> (title, kind)
    "icub": ("Simulated iCub", "sim"),
    "baxter": ("Simulated Baxter", "sim"),
    "baxter_real": ("Real Baxter recordings", "real"),
    "sarcos": ("SARCOS", "real"),
}
REAL_FILES = {"baxter_real": BAXTER_MAT, "sarcos": SARCOS_MAT}


@dataclass(frozen=True)
class Plan:
    """Sizes of one reproduction run (``--quick`` or full)."""

    quick: bool
    sim_samples: int | None  # None: the plant's default dataset size (iCub 7,958, the paper's)
    lsm_neurons: int | None  # None: TrainConfig's default liquid
    lsm_epochs: int | None  # None: TrainConfig's default
    mlp_epochs: int
    lstm_epochs: int
    lstm_stride: int
    pso_particles: tuple[int, ...]
    pso_iterations: int
    pso_epochs: int | None
    pso_neurons: tuple[int, int] | None  # PSO range of n; None: the paper's [100, 512]


def plan_for(quick: bool) -> Plan:
    """The run sizes: tiny everything for ``--quick``, the paper's sizes otherwise."""
    if quick:
        return Plan(
            quick=True,
            sim_samples=1500,
            lsm_neurons=100,
            lsm_epochs=25,
            mlp_epochs=40,
            lstm_epochs=4,
            lstm_stride=1,
            pso_particles=(2, 3),
            pso_iterations=2,
            pso_epochs=10,
            pso_neurons=(100, 110),
        )
    return Plan(
        quick=False,
        sim_samples=None,
        lsm_neurons=None,
        lsm_epochs=None,
        mlp_epochs=300,
        lstm_epochs=8,
        lstm_stride=1,
        pso_particles=(4, 8, 12),
        pso_iterations=8,
        pso_epochs=None,
        pso_neurons=None,
    )


class Progress:
    """One line per step on stderr, with elapsed time and the step count (why: full mode runs for hours)."""

    def __init__(self, total: int) -> None:
        self.t0 = time.perf_counter()
        self.total = total
        self.done = 0

    def elapsed(self) -> float:
        return time.perf_counter() - self.t0

    def line(self, msg: str) -> None:
        print(f"[reproduce {self.elapsed():7.1f} s] {msg}", file=sys.stderr, flush=True)

    def step(self, msg: str) -> None:
        self.done += 1
        self.line(f"({self.done}/{self.total}) {msg}")


# ---------------------------------------------------------------- datasets
def dataset_info(ds: Dataset) -> dict:
    """What the report says about a dataset: source, sizes, split, joints."""
    from nirc.metrics import test_indices

    return {
        "plant": ds.plant,
        "source": ds.meta.get("source", ""),
        "samples": ds.n,
        "train_end": ds.train_end,
        "test_samples": int(len(test_indices(ds))),
        "dof": ds.dof,
        "joints": ds.joints,
        "episodes": int(len(ds.episode_starts())),
        "dt": ds.dt,
    }


def load_datasets(plants: tuple[str, ...], plan: Plan, seed: int, log: Progress) -> dict[str, dict]:
    """``{key: {"ds": Dataset} | {"reason": why not}}`` for every dataset of the report, in order."""
    from runtime.collect import collect_dataset

    out: dict[str, dict] = {}
    for key in SIM_PLANTS:
        if key not in plants:
            out[key] = {"reason": f"not run: --plant {plants[0]} restricts the simulated datasets"}
            continue
        log.step(f"{key}: simulating the default-profile plant ({plan.sim_samples or 'default'} samples)")
        out[key] = {"ds": collect_dataset(key, samples=plan.sim_samples, seed=seed, progress=False)}
    folder = shared_datasets_dir()
    for key, name in REAL_FILES.items():
        path = folder / name
        log.step(f"{key}: loading {path}")
        if not path.is_file():
            out[key] = {"reason": f"not available: {path} not found"}
            log.line(f"{key}: not available ({path} not found)")
            continue
        try:
            ds = load_dataset(path)
        except NircError as e:
            out[key] = {"reason": f"not available: {e}"}
            log.line(f"{key}: not available ({e})")
            continue
        out[key] = {"ds": ds}
    return out


# ---------------------------------------------------------------- models
def lsm_config(
    plan: Plan, seed: int, prev_torque: bool = True, encoding: str = "delta", epochs: int | None = None
) -> TrainConfig:
    """TrainConfig of the run: the training defaults, sized by the plan (liquid size, epochs)."""
    from models.lsm import TrainConfig

    base = TrainConfig()
    liquid = replace(base.liquid, seed=seed)
    if plan.lsm_neurons is not None:
        liquid = replace(liquid, neurons=plan.lsm_neurons)
    cfg = replace(
        base,
        encoding=encoding,
        liquid=liquid,
        seed=seed,
        prev_torque=prev_torque,
        residual=base.residual and prev_torque,
    )
    ep = epochs if epochs is not None else plan.lsm_epochs
    return replace(cfg, epochs=ep) if ep is not None else cfg


def score_lsm(ds: Dataset, cfg: TrainConfig, progress: bool = True) -> dict:
    """Train the LSM, compile it for the numpy reference target and score it with ``nirc eval``'s code.

    Going through the compiler scores exactly what would be deployed (encoder, liquid, readout).
    """
    from models.lsm import train_lsm
    from nirc.commands.evaluate import evaluate
    from nirc.commands.train import calibration_raster
    from nirc.compiler import compile_graph
    from nirc.frontend import model_to_graph

    model = train_lsm(ds, cfg, progress=progress)
    art = compile_graph(model_to_graph(model), "numpy", calibration_raster=calibration_raster(model, ds))
    r = evaluate(art, ds)
    h = model["history"]
    return {
        "nmse": r["nmse"],
        "nmse_mean": r["nmse_mean"],
        "train_seconds": float(h["train_seconds"]),
        "val_nmse_mean": float(h["val_nmse_mean"]),
        "spikes_per_sample": float(r["spikes_per_sample"]),
        "config": {
            "encoding": cfg.encoding,
            "neurons": cfg.liquid.neurons,
            "steps": cfg.steps,
            "epochs": cfg.epochs,
            "prev_torque": cfg.prev_torque,
            "residual": cfg.residual,
            "best_epoch": h.get("best_epoch"),
            "seed": cfg.seed,
        },
    }


def _learned(fn: Callable, ds: Dataset, **kw: Any) -> dict:
    """Run one learned baseline and flatten its result into a table row."""
    r = fn(ds, **kw)
    s = r.score(ds)
    return {**s, "train_seconds": r.train_seconds, "val_nmse_mean": r.val_nmse_mean, "config": r.config}


def accuracy_rows(ds: Dataset, plan: Plan, seed: int, log: Progress, name: str) -> dict[str, dict]:
    """Every row of the accuracy table on one dataset: ``{row: {"nmse", "nmse_mean", ...} | {"reason"}}``."""
    from models.baselines import baseline_table
    from models.learned_baselines import esn_baseline, lstm_baseline, mlp_baseline
    from nirc.commands.evaluate import nominal_rnea_for

    jobs: list[tuple[str, Callable[[], dict]]] = [
        (LSM_PREV, lambda: score_lsm(ds, lsm_config(plan, seed, True))),
        (LSM_NOPREV, lambda: score_lsm(ds, lsm_config(plan, seed, False))),
    ]
    for pt in (True, False):
        sfx = "prev torque" if pt else "no prev torque"
        jobs += [
            (
                f"MLP ({sfx})",
                lambda pt=pt: _learned(mlp_baseline, ds, prev_torque=pt, epochs=plan.mlp_epochs, seed=seed),
            ),
            (f"PC-ESN ({sfx})", lambda pt=pt: _learned(esn_baseline, ds, prev_torque=pt, seed=seed)),
            (
                f"LSTM ({sfx})",
                lambda pt=pt: _learned(
                    lstm_baseline,
                    ds,
                    prev_torque=pt,
                    epochs=plan.lstm_epochs,
                    stride=plan.lstm_stride,
                    seed=seed,
                ),
            ),
        ]
    rows: dict[str, dict] = {}
    for row, job in jobs:
        try:
            rows[row] = job()
        except NircError as e:  # reported in the table, never dropped silently
            rows[row] = {"reason": f"failed: {e}"}
        r = rows[row]
        log.step(
            f"{name}: {row}: "
            + (
                f"test nMSE {r['nmse_mean']:.5f} ({r['train_seconds']:.1f} s)"
                if "nmse_mean" in r
                else r["reason"]
            )
        )
    rnea = nominal_rnea_for(ds)
    base = baseline_table(ds, rnea)
    rows["persistence"] = base["persistence"]
    rows["extrapolation"] = base["extrapolation"]
    rows["nominal RNEA"] = base.get("nominal_rnea") or {
        "reason": "not available: no nominal robot model for this recording"
    }
    log.step(
        f"{name}: baselines: persistence {base['persistence']['nmse_mean']:.5f}, extrapolation "
        f"{base['extrapolation']['nmse_mean']:.5f}"
        + (f", nominal RNEA {base['nominal_rnea']['nmse_mean']:.5f}" if "nominal_rnea" in base else "")
    )
    return {r: rows[r] for r in ROWS}


def verdict(rows: dict[str, dict]) -> dict:
    """Measured verdicts: does the LSM beat the best trivial baseline; which row is best overall."""
    scored = {k: v["nmse_mean"] for k, v in rows.items() if "nmse_mean" in v}
    trivial = min(TRIVIAL, key=lambda k: scored[k])
    out: dict[str, Any] = {"best_trivial": trivial, "best_trivial_nmse": scored[trivial]}
    if LSM_PREV in scored:
        out["lsm_nmse"] = scored[LSM_PREV]
        out["lsm_beats_best_trivial"] = bool(scored[LSM_PREV] < scored[trivial])
        t = scored[trivial]
        out["lsm_ratio_to_best_trivial"] = scored[LSM_PREV] / t if t > 0 else math.inf
    best = min(scored, key=lambda k: scored[k])
    out["best_overall"], out["best_overall_nmse"] = best, scored[best]
    learned = [k for k in scored if k not in (*TRIVIAL, "nominal RNEA")]
    if learned:
        bl = min(learned, key=lambda k: scored[k])
        out["best_learned"], out["best_learned_nmse"] = bl, scored[bl]
    return out


def encoding_table(
    datasets: dict[str, dict], accuracy: dict[str, dict], plan: Plan, seed: int, log: Progress
) -> dict[str, dict]:
    """``{plant: {encoding: {"prev torque": row, "no prev torque": row}}}``.

    The delta rows are the accuracy table's LSM rows (same config and seed, so the same model).
    """
    out: dict[str, dict] = {}
    for key in SIM_PLANTS:
        if "ds" not in datasets[key]:
            continue
        ds = datasets[key]["ds"]
        out[key] = {}
        for enc in ENCODINGS:
            out[key][enc] = {}
            for pt, row in ((True, LSM_PREV), (False, LSM_NOPREV)):
                sfx = "prev torque" if pt else "no prev torque"
                if enc == "delta":
                    out[key][enc][sfx] = accuracy[key]["rows"][row]  # same config and seed: the same model
                    continue
                try:
                    out[key][enc][sfx] = score_lsm(ds, lsm_config(plan, seed, pt, enc))
                except NircError as e:
                    out[key][enc][sfx] = {"reason": f"failed: {e}"}
                r = out[key][enc][sfx]
                log.step(
                    f"{key}: {enc} encoding, {sfx}: "
                    + (f"test nMSE {r['nmse_mean']:.5f}" if "nmse_mean" in r else r["reason"])
                )
    return out


def pso_curves(ds: Dataset, key: str, plan: Plan, seed: int, log: Progress) -> dict:
    """One PSO search per particle count on ``ds``: best validation nMSE so far per iteration."""
    from models.pso import pso_search

    base = lsm_config(plan, seed, True, "delta", epochs=plan.pso_epochs)
    bounds = {"neurons": plan.pso_neurons} if plan.pso_neurons else None
    runs = []
    for n in plan.pso_particles:
        workers = max(1, min(n, os.cpu_count() or 1))
        _, hist = pso_search(
            ds,
            base,
            particles=n,
            iterations=plan.pso_iterations,
            workers=workers,
            seed=seed,
            bounds=bounds,
            progress=True,
        )
        runs.append(
            {
                "particles": n,
                "iterations": plan.pso_iterations,
                "best_so_far": list(hist["best_so_far"]),
                "best_cost": hist["best_cost"],
                "best_liquid": hist["best_liquid"],
                "seconds": hist["seconds"],
                "workers": workers,
            }
        )
        log.step(
            f"{key}: PSO with {n} particles × {plan.pso_iterations} iterations: best validation nMSE "
            f"{hist['best_cost']:.5f} ({hist['seconds']:.1f} s)"
        )
    return {
        "dataset": key,
        "epochs": base.epochs,
        "neurons_range": list(plan.pso_neurons or (100, 512)),
        "runs": runs,
    }


# ---------------------------------------------------------------- figures (matplotlib, no pyplot state)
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


# ---------------------------------------------------------------- report
def _f(v: float) -> str:
    """Four significant digits: nMSE values span 1e-4 .. 10 across models."""
    return f"{v:.4g}" if np.isfinite(v) else str(v)


MODELS_TEXT = (
    "Models: the LSM with and without the previous applied torque as readout input; MLP, PC-ESN and "
    "LSTM on the raw state (q, q̇, q̈) with and without it; persistence (τ[k−1]), linear extrapolation "
    "(2τ[k−1] − τ[k−2]) and the nominal rigid-body model (RNEA on the plant's nominal parameters, "
    "simulated plants only). The prev-torque variants of the learned models predict the residual "
    'τ[k] − τ[k−1], as the LSM\'s readout does. "The best trivial baseline" is the better of '
    "persistence and extrapolation."
)
QUICK_TEXT = (
    "> Quick mode: small simulated datasets, tiny liquids, few epochs and a tiny swarm (the real "
    "recordings are used whole). The numbers show that the pipeline works end to end; they are not "
    "the paper's protocol. Run without `--quick` for that."
)
PAPER_TABLE_II = (
    "For reference, the paper's Table II reports MSE 0.0177 / 0.0204 / 0.0183 (delta / direct / "
    "rate) on BaxterRand and 0.146 / 0.229 / 0.149 on iCub, on its own data and protocol."
)
MODEL_NOTES = [
    "- LSM: `models.lsm.train_lsm` with the training defaults (sized by the mode), compiled for the "
    "numpy reference target and scored by `nirc eval`'s code on the test split.",
    "- MLP: the LSM readout's network and trainer (`fit_mlp`, same hidden sizes, Adam, early "
    "stopping on the validation tail) on the normalized state instead of spike counts.",
    "- PC-ESN (after Polydoros et al. 2015): principal components of the input (offline PCA of the "
    "training split, in place of the original's online Hebbian layer) → 100-unit leaky tanh "
    "reservoir, spectral radius 0.9 → ridge readout on [reservoir state, input]; leak and ridge "
    "strength chosen on the validation tail; the readout is fitted offline (the original learns "
    "online). The prev-torque variant feeds the previous applied torque to the reservoir and the "
    "readout.",
    "- LSTM: one layer, 64 hidden units, truncated BPTT on 32-sample windows, prediction from the "
    "window ending at each sample; best epoch on the validation tail.",
    "- All learned models use the LSM's split: training samples before `train_end`, the last 15 % "
    "of them for validation; inputs normalized with training-split statistics.",
]


def accuracy_markdown(entry: dict) -> list[str]:
    """The accuracy table of one dataset plus its two measured verdict lines."""
    info, rows, v = entry["info"], entry["rows"], entry["verdict"]
    joints = info["joints"]
    lines = ["| model | " + " | ".join(joints) + " | **mean** | fit s |", "|" + "---|" * (len(joints) + 3)]
    for name in ROWS:
        r = rows[name]
        if "nmse_mean" not in r:
            lines.append(f"| {name} | " + r["reason"] + " |" + " |" * (len(joints) + 1))
            continue
        mean = _f(r["nmse_mean"])
        if name == v["best_overall"]:
            mean = f"**{mean}**"
        fit = f"{r['train_seconds']:.1f}" if "train_seconds" in r else "–"
        lines.append(f"| {name} | " + " | ".join(_f(x) for x in r["nmse"]) + f" | {mean} | {fit} |")
    lines.append("")
    t, tn = v["best_trivial"], _f(v["best_trivial_nmse"])
    if "lsm_nmse" in v:
        does = "**beats**" if v["lsm_beats_best_trivial"] else "does **not** beat"
        lines.append(
            f"- LSM vs the best trivial baseline: the LSM (prev torque) reaches mean nMSE "
            f"{_f(v['lsm_nmse'])}, the best trivial baseline ({t}) {tn}: the LSM {does} it "
            f"(ratio {v['lsm_ratio_to_best_trivial']:.4f})."
        )
    else:
        lines.append(f"- The LSM could not be scored here (see its row); best trivial baseline: {t} {tn}.")
    best = f"- Best model overall: **{v['best_overall']}** (mean nMSE {_f(v['best_overall_nmse'])})"
    if "best_learned" in v:
        best += f"; best learned model: {v['best_learned']} ({_f(v['best_learned_nmse'])})"
    lines.append(best + ".")
    return lines


def _encoding_markdown(enc: dict) -> list[str]:
    """Table II: one row per (plant, readout variant), one column per encoding."""
    L = [
        "LSM test nMSE (mean over joints) with delta, direct and rate encoding; same liquid, seed "
        "and readout otherwise.",
        "",
        "| dataset | readout | delta | direct | rate | best |",
        "|---|---|---|---|---|---|",
    ]
    for p, by_enc in enc.items():
        for sfx in ("prev torque", "no prev torque"):
            vals = {e: by_enc[e][sfx].get("nmse_mean", math.nan) for e in ENCODINGS}
            ok = {e: x for e, x in vals.items() if np.isfinite(x)}
            best = min(ok, key=lambda e: ok[e]) if ok else "–"
            cells = [(_f(vals[e]) if e in ok else by_enc[e][sfx].get("reason", "n/a")) for e in ENCODINGS]
            L.append(f"| {DATASETS[p][0]} | {sfx} | " + " | ".join(cells) + f" | {best} |")
    return L


def _pso_markdown(pso: dict) -> list[str]:
    """Fig. 9 as a table: the best-so-far curve and the best liquid of each particle count."""
    lo, hi = pso["neurons_range"]
    L = [
        f"On {DATASETS[pso['dataset']][0]}; objective: validation nMSE on the tail of the training "
        f"split (LSM with {pso['epochs']} readout epochs, n ∈ [{lo}, {hi}] and the paper's Table I "
        "ranges otherwise).",
        "",
        "| particles | iterations | best validation nMSE per iteration | best liquid | s |",
        "|---|---|---|---|---|",
    ]
    for r in pso["runs"]:
        liq = ", ".join(
            f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}" for k, v in r["best_liquid"].items()
        )
        curve = " → ".join(_f(c) for c in r["best_so_far"])
        L.append(f"| {r['particles']} | {r['iterations']} | {curve} | {liq} | {r['seconds']:.0f} |")
    return L


def report_markdown(res: dict) -> str:
    """The whole ``report.md``: the three experiments, their figures and the measured verdicts."""
    quick = res["plan"]["quick"]
    L: list[str] = ["# nirc reproduce: the paper's experiments", ""]
    L.append(
        f"Mode: **{'quick' if quick else 'full'}**, seed {res['seed']}, simulated plants: "
        f"{', '.join(res['plants'])}; run took {res['seconds']:.0f} s. Every number below was "
        "measured in this run (nMSE = test MSE / test-split torque variance per joint, DESIGN §2; "
        "all models are scored on the same test samples)."
    )
    if quick:
        L += ["", QUICK_TEXT]
    L += ["", "## 1. Accuracy comparison (paper Figs. 6 and 7)", "", MODELS_TEXT]
    for key, (title, kind) in DATASETS.items():
        e = res["accuracy"][key]
        L += ["", f"### {title}", ""]
        if "rows" not in e:
            L.append(f"{title}: {e['reason']}.")
            continue
        i = e["info"]
        whole = " (the whole recording, in every mode)" if kind == "real" else ""
        L.append(
            f"Source `{i['source'] or i['plant']}`: {i['samples']} samples ({i['episodes']} "
            f"episode(s)), train [0, {i['train_end']}), {i['test_samples']} test samples{whole}."
        )
        L += ["", f"![accuracy {title}]({e['figure']})", ""]
        L += accuracy_markdown(e)
    L += ["", f"Mean nMSE of every model on every dataset: ![summary]({res['summary_figure']})", ""]
    L += ["## 2. Spike encoding (paper Table II)", ""]
    if res["encoding"]:
        L += _encoding_markdown(res["encoding"])
        L += ["", f"![encoding]({res['encoding_figure']})", "", PAPER_TABLE_II]
    else:
        L.append("Not run: no simulated dataset in this run.")
    L += ["", "## 3. PSO search of the liquid (paper Fig. 9)", ""]
    if res["pso"]:
        L += _pso_markdown(res["pso"])
        L += ["", f"![pso]({res['pso']['figure']})"]
    else:
        L.append("Not run: no simulated dataset in this run.")
    L += ["", "## Models, as run", "", *MODEL_NOTES]
    return "\n".join(L) + "\n"


# ---------------------------------------------------------------- command
def run_reproduce(
    output: str | os.PathLike, plants: tuple[str, ...] = SIM_PLANTS, quick: bool = False, seed: int = 0
) -> dict:
    """Run the three experiments and write ``report.md``, ``results.json`` and the PNGs into ``output``.

    Returns the results dict (what ``results.json`` holds).
    """
    import torch

    for p in plants:
        if p not in SIM_PLANTS:
            raise NircError(f"unknown plant {p!r}; valid: {', '.join(SIM_PLANTS)}")
    out = Path(output)
    if out.exists() and not out.is_dir():
        raise NircError(f"{out}: exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    plan = plan_for(quick)
    # One intra-op thread: the models here are small, and on a shared machine torch's spinning OpenMP
    # workers made a 40-epoch MLP fit 10-20x slower with 2 threads than with 1 (measured).
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _run(out, plants, plan, seed)
    finally:
        torch.set_num_threads(threads)


def _run(out: Path, plants: tuple[str, ...], plan: Plan, seed: int) -> dict:
    real_present = sum((shared_datasets_dir() / f).is_file() for f in REAL_FILES.values())
    n_sets = len(plants) + real_present
    total = (
        len(plants)
        + len(REAL_FILES)
        + n_sets * (len(ROWS) - 2)
        + len(plants) * 4
        + (len(plan.pso_particles) if plants else 0)
    )
    log = Progress(total)
    mode = "quick" if plan.quick else "full"
    log.line(f"{mode} mode, plants {', '.join(plants)}, seed {seed}, output {out}")
    datasets = load_datasets(plants, plan, seed, log)

    accuracy: dict[str, dict] = {}
    for key, d in datasets.items():
        if "ds" not in d:
            accuracy[key] = {"reason": d["reason"]}
            continue
        ds = d["ds"]
        rows = accuracy_rows(ds, plan, seed, log, key)
        fig = f"accuracy_{key}.png"
        plot_accuracy(DATASETS[key][0], ds.joints, rows, out / fig)
        accuracy[key] = {"info": dataset_info(ds), "rows": rows, "verdict": verdict(rows), "figure": fig}
    plot_summary(accuracy, out / "accuracy_summary.png")

    enc = encoding_table(datasets, accuracy, plan, seed, log)
    if enc:
        plot_encoding(enc, out / "encoding.png")

    pso: dict = {}
    first = next((k for k in SIM_PLANTS if "ds" in datasets[k]), None)
    if first is not None:
        pso = pso_curves(datasets[first]["ds"], first, plan, seed, log)
        pso["figure"] = "pso.png"
        plot_pso(pso, out / "pso.png")

    res = {
        "format": "nirc-reproduce",
        "version": 1,
        "seed": seed,
        "plants": list(plants),
        "plan": asdict(plan),
        "accuracy": accuracy,
        "summary_figure": "accuracy_summary.png",
        "encoding": enc,
        "encoding_figure": "encoding.png" if enc else None,
        "pso": pso,
        "seconds": log.elapsed(),
    }
    atomic_write_text(out / "results.json", json.dumps(plain(res), indent=2) + "\n")
    atomic_write_text(out / "report.md", report_markdown(res))  # last: its presence means the run finished
    log.line(f"wrote {out / 'report.md'}, {out / 'results.json'} and the figures")
    return res


def run_reproduce_command(args) -> None:
    """CLI entry: ``args.plant`` (None = both), ``args.quick``, ``args.output``, ``args.seed``."""
    plants = (args.plant,) if args.plant else SIM_PLANTS
    res = run_reproduce(args.output, plants, bool(args.quick), int(args.seed))
    for key, e in res["accuracy"].items():
        title = DATASETS[key][0]
        if "verdict" not in e:
            print(f"{title}: {e['reason']}")
            continue
        v = e["verdict"]
        lsm = (
            f"LSM {v['lsm_nmse']:.5f} {'beats' if v['lsm_beats_best_trivial'] else 'does NOT beat'} "
            f"{v['best_trivial']} {v['best_trivial_nmse']:.5f}"
            if "lsm_nmse" in v
            else "LSM not scored"
        )
        print(f"{title}: {lsm}; best overall {v['best_overall']} {v['best_overall_nmse']:.5f}")
    print(f"wrote {Path(args.output) / 'report.md'} ({res['seconds']:.0f} s)")
