"""Closed-loop benchmark (`nirc bench`): control-step latency and real-time factor of the shipped
default model on every target that loads here, on a short reaching run of each plant."""

from __future__ import annotations

import numpy as np

from runtime.cli_run import artifact_for, backend_missing, default_model_path, run_model
from runtime.loop import make_reference
from runtime.plant import make_plant

TARGETS = ("fixedpoint", "numpy", "torch", "onnx")


def closed_loop_bench(quick: bool = False, plants: tuple[str, ...] = ("icub", "baxter")) -> dict:
    seconds = 2.0 if quick else 10.0
    out: dict = {"seconds": seconds, "runs": []}
    print(
        f"closed loop ({seconds:g} s of reaching, shipped models): "
        "target, p50 / p99 latency, real-time factor"
    )
    for plant_name in plants:
        ref = make_reference(make_plant(plant_name), seconds, seed=0)
        model = str(default_model_path(plant_name))
        for t in TARGETS:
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
