"""`nirc reproduce --quick`: the report holds all three experiments, every model row and its figures.

Slow (a full quick run, about 1.5–3 minutes on 2 cores): deselect with ``-m 'not slow'``.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from nirc.cli import main
from nirc.commands.reproduce import DATASETS, ROWS
from nirc.encoding import ENCODINGS

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

pytestmark = pytest.mark.slow


def _run(out: Path, *extra: str) -> tuple[str, dict]:
    assert main(["reproduce", "--quick", "-o", str(out), *extra]) == 0
    return (out / "report.md").read_text(), json.loads((out / "results.json").read_text())


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory) -> tuple[Path, str, dict]:
    out = tmp_path_factory.mktemp("reproduce")
    report, res = _run(out)
    return out, report, res


def _figures(report: str) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report)


def test_report_has_three_experiments_and_every_row(quick_run):
    out, report, res = quick_run
    for heading in ("## 1. Accuracy comparison", "## 2. Spike encoding", "## 3. PSO search"):
        assert heading in report
    available = [k for k in DATASETS if "rows" in res["accuracy"][k]]
    assert {"icub", "baxter"} <= set(available)  # the simulated datasets always run
    for key, (title, _) in DATASETS.items():
        assert f"### {title}" in report
        if key not in available:
            assert "not available" in res["accuracy"][key]["reason"]  # said plainly, never dropped
    # every model and baseline row, once per available dataset
    for name in ROWS:
        assert report.count(f"| {name} |") == len(available), name
    assert report.count("Best model overall:") == len(available)
    assert report.count("LSM vs the best trivial baseline") == len(available)
    assert "| dataset | readout | " + " | ".join(ENCODINGS) + " | best |" in report
    assert "| Simulated iCub | prev torque |" in report and "| Simulated Baxter | no prev torque |" in report


def test_figures_exist_and_are_pngs(quick_run):
    out, report, res = quick_run
    figs = _figures(report)
    expected = {f"accuracy_{k}.png" for k in DATASETS if "rows" in res["accuracy"][k]}
    assert expected | {"accuracy_summary.png", "encoding.png", "pso.png"} <= set(figs)
    for f in figs:
        data = (out / f).read_bytes()
        assert len(data) > 1000 and data.startswith(PNG_MAGIC), f


def test_verdicts_follow_the_measured_numbers(quick_run):
    _, _, res = quick_run
    for e in res["accuracy"].values():
        if "rows" not in e:
            continue
        rows, v = e["rows"], e["verdict"]
        scored = {k: r["nmse_mean"] for k, r in rows.items() if "nmse_mean" in r}
        trivial = min(("persistence", "extrapolation"), key=scored.get)
        assert v["best_trivial"] == trivial
        assert v["lsm_beats_best_trivial"] == (scored["LSM (prev torque)"] < scored[trivial])
        assert v["best_overall"] == min(scored, key=scored.get)
        assert len(rows["LSM (prev torque)"]["nmse"]) == e["info"]["dof"]
        if e["info"]["plant"] in ("icub", "baxter"):
            assert "nmse_mean" in rows["nominal RNEA"]  # simulated plants have a robot model


def test_encoding_and_pso_results(quick_run):
    _, _, res = quick_run
    for plant in ("icub", "baxter"):
        for enc in ("delta", "direct", "rate", "population", "hybrid"):
            for sfx in ("prev torque", "no prev torque"):
                assert res["encoding"][plant][enc][sfx]["nmse_mean"] > 0
    runs = res["pso"]["runs"]
    assert len(runs) == len(res["plan"]["pso_particles"]) >= 2
    for r in runs:
        curve = r["best_so_far"]
        assert len(curve) == r["iterations"]
        assert all(b <= a for a, b in zip(curve, curve[1:], strict=False))  # best so far never worsens


def test_without_shared_datasets_and_one_plant(tmp_path, monkeypatch):
    empty = tmp_path / "no_shared"
    empty.mkdir()
    monkeypatch.setenv("NIRC_SHARED", str(empty))
    report, res = _run(tmp_path / "out", "--plant", "icub")
    assert "rows" in res["accuracy"]["icub"]
    assert res["accuracy"]["baxter"]["reason"].startswith("not run: --plant icub")
    for key in ("baxter_real", "sarcos"):
        assert res["accuracy"][key]["reason"].startswith("not available")
        assert f"{DATASETS[key][0]}: not available" in report
    for name in ROWS:
        assert report.count(f"| {name} |") == 1
    assert set(res["encoding"]) == {"icub"} and res["pso"]["dataset"] == "icub"


def test_learning_curve_section(quick_run):
    out, report, res = quick_run
    assert "## 4. Learning curve without torque input" in report
    assert (out / res["curve_figure"]).read_bytes()[:8] == PNG_MAGIC
    for c in res["curves"]:
        assert c["sizes"] == sorted(c["sizes"]) and len(c["lsm"]) == len(c["mlp"]) == len(c["sizes"])
        assert all(v is not None and v > 0 for v in c["lsm"] + c["mlp"]), c.get("failures")
        assert c["rnea"] is not None and f"| {c['sizes'][-1]} |" in report
