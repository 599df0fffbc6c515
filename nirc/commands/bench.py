"""`nirc bench`: throughput of every backend (single stream and batched, default and 10,000-neuron
liquids, with peak memory), liquid feature-extraction throughput, and closed-loop latency.

Every figure is measured here and now; each case runs in a fresh worker process so that its
peak resident memory (ru_maxrss) is its own. Nothing is compared with a hard-coded result except
the Lava reference the design quotes, which is printed as such (not measured here).
"""

from __future__ import annotations

import multiprocessing as mp
import resource
import sys
import time
import traceback

import numpy as np

from nirc.plants import PLANT_NAMES
from nirc.targets import TARGET_NAMES, TARGETS

LAVA_REFERENCE_STEPS_PER_S = (
    350.0  # DESIGN §5/issue 5: Lava's bit-accurate Python sim, 90–200 neurons, upper end
)
INPUT_RATE = 0.1


def synthetic_liquid_graph(neurons: int, channels: int = 42, seed: int = 0):
    """The default liquid of ``models.liquid`` (its construction and statistics), resized to
    ``neurons``, as a graph with ``channels`` input channels; no host program."""
    from models.liquid import LiquidConfig, build_liquid
    from nirc.ir import Connection, Discretization, Graph, InputNode, OutputNode, Population

    cfg = LiquidConfig(neurons=neurons, seed=seed)
    liq = build_liquid(cfg, channels)
    lif = cfg.lif_params(liq)
    return Graph(
        inputs={"input": InputNode("input", channels)},
        populations={
            "liquid": Population(
                "liquid", neurons, lif.delta_i, lif.delta_v, lif.v_th, lif.bias, lif.refractory
            )
        },
        connections={
            "input_to_liquid": Connection("input_to_liquid", "input", "liquid", liq.w_in),
            "liquid_to_liquid": Connection("liquid_to_liquid", "liquid", "liquid", liq.w_rec),
        },
        outputs={"counts": OutputNode("counts", "liquid")},
        discretization=Discretization(dt=1e-3, steps_per_sample=10),
    )


def _case(target: str, neurons: int, steps: int, batch: int, out) -> None:
    try:
        from backends.registry import load_executor
        from nirc.compiler import compile_graph

        g = synthetic_liquid_graph(neurons)
        t0 = time.perf_counter()
        art = compile_graph(g, target)
        compile_s = time.perf_counter() - t0
        ex = load_executor(art)
        rng = np.random.default_rng(0)
        raster = (rng.random((steps, 42)) < INPUT_RATE).astype(np.uint8)
        if batch > 1:
            if not hasattr(ex, "run_batch"):
                out.put({"skipped": f"{target} has no batched mode"})
                return
            rasters = np.broadcast_to(raster, (batch, *raster.shape)).copy()
            ex.run_batch(rasters[:, :10])
            t0 = time.perf_counter()
            ex.run_batch(rasters)
            wall = time.perf_counter() - t0
        else:
            ex.run_raster(raster[:10])
            t0 = time.perf_counter()
            ex.run_raster(raster)
            wall = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        out.put(
            {
                "steps_per_s": steps * batch / wall,
                "stream_steps_per_s": steps / wall,
                "wall_s": wall,
                "compile_s": compile_s,
                "peak_rss_mb": rss,
                "spikes": int(ex.counters.spikes),
            }
        )
    except Exception as e:  # a missing or broken backend is reported, not fatal to the table
        out.put({"error": f"{type(e).__name__}: {e}", "trace": traceback.format_exc(limit=3)})


def run_case(target: str, neurons: int, steps: int, batch: int = 1, timeout: float = 600) -> dict:
    ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else mp.get_context()
    q = ctx.Queue()
    p = ctx.Process(target=_case, args=(target, neurons, steps, batch, q))
    p.start()
    try:
        res = q.get(timeout=timeout)
    except Exception:
        res = {"error": f"timed out after {timeout:.0f} s"}
    p.join(5)
    if p.is_alive():
        p.kill()
    return {"target": target, "neurons": neurons, "batch": batch, "steps": steps, **res}


def feature_throughput(samples: int = 2000) -> dict:
    """Liquid feature extraction (training path): samples per second on the default liquid."""
    from models.liquid import build_liquid
    from models.lsm import TrainConfig, liquid_counts, liquid_network
    from nirc.encoding import Encoder

    cfg = TrainConfig()
    rng = np.random.default_rng(0)
    x = np.cumsum(rng.normal(0, 0.05, (samples, 21)), axis=0)
    enc = Encoder(cfg.encoding, 21, cfg.steps, **cfg.encoder_params(np.full(21, 0.01)))
    liq = build_liquid(cfg.liquid, enc.channels)
    net = liquid_network(liq, cfg.liquid, enc.channels)
    t0 = time.perf_counter()
    liquid_counts(net, enc, x, np.zeros(samples, dtype=int), cfg.steps)
    wall = time.perf_counter() - t0
    return {
        "samples": samples,
        "neurons": cfg.liquid.neurons,
        "steps_per_sample": cfg.steps,
        "samples_per_s": samples / wall,
    }


def closed_loop_bench(quick: bool = False, plants: tuple[str, ...] = PLANT_NAMES) -> dict:
    """Control-step latency and real-time factor of the shipped default model on every target
    that loads here, on a short reaching run of each plant."""
    from backends.registry import backend_missing
    from nirc.commands.run import default_model_path, run_model
    from nirc.compiler import artifact_for
    from runtime.loop import make_reference
    from runtime.plant import make_plant

    seconds = 2.0 if quick else 10.0
    out: dict = {"seconds": seconds, "runs": []}
    print(
        f"closed loop ({seconds:g} s of reaching, shipped models): "
        "target, p50 / p99 latency, real-time factor"
    )
    for plant_name in plants:
        ref = make_reference(make_plant(plant_name), seconds, seed=0)
        model = str(default_model_path(plant_name))
        for t in TARGET_NAMES:
            why = backend_missing(t)
            if why:
                out["runs"].append({"plant": plant_name, "target": t, "skipped": why})
                continue
            res = run_model(ref, artifact_for(model, t), "applied", progress=False)
            lat = np.asarray(res.latency_s)
            row = {
                "plant": plant_name,
                "target": t,
                "latency_p50_s": float(np.percentile(lat, 50)),
                "latency_p99_s": float(np.percentile(lat, 99)),
                "realtime_factor": seconds / res.wall_s if res.wall_s > 0 else float("inf"),
                "stable": res.stable,
            }
            out["runs"].append(row)
            print(
                f"  {plant_name:7s} {t:11s} {row['latency_p50_s'] * 1e3:6.3f} / "
                f"{row['latency_p99_s'] * 1e3:6.3f} ms"
                f"   x{row['realtime_factor']:.0f}  (target p99 ≤ 1 ms, ≥ 10x)"
            )
    return out


def run_bench_command(a) -> None:
    from nirc.outputs import check_outputs

    check_outputs([(a.json, "--json")])
    quick = bool(getattr(a, "quick", False))
    steps_small, steps_big = (500, 50) if quick else (5000, 300)
    results = {"backends": [], "machine": {"cpus": mp.cpu_count()}}
    from models.liquid import LiquidConfig

    n_default = LiquidConfig().neurons
    batched = [t.name for t in TARGETS.values() if t.batched]
    cases = [(t, n_default, steps_small, 1) for t in TARGET_NAMES]
    cases += [(t, n_default, steps_small // 5, 64) for t in batched]
    cases += [(t.name, 10_000, steps_big, 1) for t in TARGETS.values() if t.large_networks]
    if not quick:
        cases += [(t, 10_000, steps_big // 5, 16) for t in batched]
    print(
        f"{'target':12s} {'neurons':>8s} {'batch':>6s} {'steps/s':>12s} {'per stream':>11s} {'peak MB':>8s}"
    )
    for t, n, s, b in cases:
        r = run_case(t, n, s, b)
        results["backends"].append(r)
        if "error" in r or "skipped" in r:
            print(f"{t:12s} {n:8d} {b:6d}   {r.get('error') or r.get('skipped')}")
        else:
            print(
                f"{t:12s} {n:8d} {b:6d} {r['steps_per_s']:12.0f} {r['stream_steps_per_s']:11.0f} "
                f"{r['peak_rss_mb']:8.0f}"
            )
        sys.stdout.flush()
    integer = {t.name for t in TARGETS.values() if t.integer}  # the bit-accurate sim Lava is compared with
    fp = [
        r
        for r in results["backends"]
        if r["target"] in integer and r["neurons"] == n_default and r["batch"] == 1 and "steps_per_s" in r
    ]
    if fp:
        ratio = fp[0]["steps_per_s"] / LAVA_REFERENCE_STEPS_PER_S
        results["fixedpoint_vs_lava_reference"] = ratio
        print(
            f"fixed point, {n_default} neurons: {fp[0]['steps_per_s']:.0f} steps/s = "
            f"{ratio:.0f}x the Lava reference "
            f"({LAVA_REFERENCE_STEPS_PER_S:.0f} steps/s, quoted by the design, not measured here; "
            "target ≥ 100x)"
        )
    ft = feature_throughput(500 if quick else 2000)
    results["feature_extraction"] = ft
    print(
        f"liquid feature extraction: {ft['samples_per_s']:.0f} samples/s ({ft['neurons']} neurons, "
        f"T={ft['steps_per_sample']})"
    )
    results["closed_loop"] = closed_loop_bench(quick=quick)
    if a.json:
        from nirc.jsonutil import write_json

        write_json(a.json, results)
        print(f"wrote {a.json}")
