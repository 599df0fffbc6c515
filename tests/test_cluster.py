"""Parallel search and data generation (DESIGN §8): one seed, one result on 1 worker, a local
process pool, Ray's local instance and a real Ray cluster; a killed worker is retried; a killed
search resumes from its checkpoint to the same result; datasets are byte-identical whatever the
number of workers.

The cluster is started by the test (``ray start --head``, 2 CPUs) inside a network namespace of its
own with loopback only (``unshare``, needs root), in a PID namespace too, so that every process it
starts dies with it; the driver runs in the same namespace and reaches the head by address.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from models.liquid import LiquidConfig
from models.lsm import TrainConfig
from models.pso import load_checkpoint, pso_search
from nirc.cluster import TaskRunner, choose_backend, require_ray
from nirc.dataset import save_dataset
from nirc.errors import NircError
from runtime.collect import collect_dataset

ROOT = Path(__file__).resolve().parents[1]
SEARCH = {"particles": 3, "iterations": 2, "seed": 5, "bounds": {"neurons": (100, 110)}, "progress": False}

# the tiny problem, also written into the subprocess scripts
SETUP = """
import torch
torch.set_num_threads(1)
from models.liquid import LiquidConfig
from models.lsm import TrainConfig
from runtime.collect import collect_dataset
ds = collect_dataset("icub", 600, progress=False)
base = TrainConfig(liquid=LiquidConfig(neurons=100), epochs=3, steps=4, hidden=[16], lr=3e-3,
                   zero_init_output=False)
SEARCH = {"particles": 3, "iterations": 2, "seed": 5, "bounds": {"neurons": (100, 110)}, "progress": False}
"""


def _outcome(cfg, hist) -> dict:
    """What must not depend on where the search ran."""
    return {
        "best_so_far": hist["best_so_far"],
        "costs": hist["costs"],
        "best_liquid": hist["best_liquid"],
        "best_seed": hist["best_seed"],
        "liquid_seed": cfg.liquid.seed,
    }


def _env() -> dict:
    return {**os.environ, "PYTHONPATH": str(ROOT), "RAY_USAGE_STATS_ENABLED": "0"}


@pytest.fixture(scope="module")
def tiny():
    ds = collect_dataset("icub", 600, progress=False)
    base = TrainConfig(
        liquid=LiquidConfig(neurons=100), epochs=3, steps=4, hidden=[16], lr=3e-3, zero_init_output=False
    )
    return ds, base


@pytest.fixture(scope="module")
def reference(tiny):
    """The single-process search."""
    ds, base = tiny
    cfg, hist = pso_search(ds, base, workers=1, backend="inline", **SEARCH)
    out = _outcome(cfg, hist)
    # the problem is not degenerate: particles differ, so a mix-up of their order would show
    assert len({c for it in out["costs"] for c in it}) == 6
    return out


def test_pool_equals_single_process(tiny, reference):
    ds, base = tiny
    cfg, hist = pso_search(ds, base, workers=2, backend="pool", **SEARCH)
    assert hist["backend"] == "pool"
    assert _outcome(cfg, hist) == reference


KILL_MARKER: Path | None = None  # set before the pool forks its workers


def kill_worker_once(ds, base, pos, seed, iteration, index):
    """Particle 1 of iteration 0 kills its worker process on its first try."""
    from models.pso import evaluate_particle

    if iteration == 0 and index == 1 and KILL_MARKER is not None and not KILL_MARKER.exists():
        KILL_MARKER.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return evaluate_particle(ds, base, pos, seed, iteration, index)


def test_pool_killed_worker_is_retried(tiny, reference, tmp_path, monkeypatch):
    ds, base = tiny
    monkeypatch.setattr(sys.modules[__name__], "KILL_MARKER", tmp_path / "killed")
    cfg, hist = pso_search(ds, base, workers=2, backend="pool", evaluate=kill_worker_once, **SEARCH)
    assert int((tmp_path / "killed").read_text()) != os.getpid()  # a worker died, not this process
    assert _outcome(cfg, hist) == reference


def test_ray_local_equals_single_process(tiny, reference):
    pytest.importorskip("ray")
    ds, base = tiny
    cfg, hist = pso_search(ds, base, workers=2, backend="auto", **SEARCH)
    assert hist["backend"] == "ray"
    assert _outcome(cfg, hist) == reference


def test_best_config_reproduces_its_cost(tiny, reference):
    """The best configuration carries the seed of the evaluation that scored it."""
    from models.lsm import train_lsm
    from models.pso import particle_config

    ds, base = tiny
    pos = np.array(list(reference["best_liquid"].values()), dtype=float)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as every evaluation runs
    try:
        val = train_lsm(ds, particle_config(base, pos, reference["best_seed"]), progress=False)
    finally:
        torch.set_num_threads(threads)
    assert val["history"]["val_nmse_mean"] == reference["best_so_far"][-1]


def test_killed_search_resumes_to_the_same_result(tiny, reference, tmp_path):
    """SIGKILL the whole search during its second iteration; --resume finishes it identically."""
    ckpt, marker = tmp_path / "search.pso-checkpoint.npz", tmp_path / "in-iteration-2"
    script = SETUP + textwrap.dedent(f"""
        import time
        from pathlib import Path
        from models.pso import evaluate_particle, pso_search

        def hang_in_second_iteration(ds, base, pos, seed, iteration, index):
            if iteration == 1:
                Path({str(marker)!r}).touch()
                time.sleep(600)
            return evaluate_particle(ds, base, pos, seed, iteration, index)

        pso_search(ds, base, workers=1, backend="inline", checkpoint={str(ckpt)!r},
                   evaluate=hang_in_second_iteration, **SEARCH)
    """)
    p = subprocess.Popen([sys.executable, "-c", script], env=_env(), start_new_session=True)
    try:
        t0 = time.monotonic()
        while not marker.exists():
            assert p.poll() is None, "the search ended before its second iteration"
            assert time.monotonic() - t0 < 120, "the search never reached its second iteration"
            time.sleep(0.2)
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
    arrays, info = load_checkpoint(ckpt)
    assert info["completed"] == 1 and info["costs"] == reference["costs"][:1]

    ds, base = tiny
    cfg, hist = pso_search(ds, base, workers=1, backend="inline", checkpoint=ckpt, resume=True, **SEARCH)
    assert hist["resumed_at"] == 1
    assert _outcome(cfg, hist) == reference
    assert load_checkpoint(ckpt)[1]["completed"] == 2


def test_resume_refuses_another_search(tiny, tmp_path):
    ds, base = tiny
    ckpt = tmp_path / "c.npz"
    pso_search(ds, base, backend="inline", checkpoint=ckpt, **{**SEARCH, "iterations": 1})
    with pytest.raises(NircError, match="another search"):
        pso_search(ds, base, backend="inline", checkpoint=ckpt, resume=True, **{**SEARCH, "seed": 6})


def _dataset_bytes(**kw) -> bytes:
    with tempfile.TemporaryDirectory() as d:
        path = save_dataset(collect_dataset("icub", 600, progress=False, episodes=3, **kw), Path(d) / "d.npz")
        return path.read_bytes()


def test_parallel_data_is_byte_identical():
    one = _dataset_bytes(workers=1)
    assert _dataset_bytes(workers=2, backend="pool") == one
    ds = collect_dataset("icub", 600, progress=False, episodes=3, workers=1)
    assert ds.episode_starts().tolist() == [0, 200, 400]
    # episode 0 is the classic single run of its length; later episodes are other runs
    single = collect_dataset("icub", 200, progress=False)
    assert np.array_equal(ds.tau[:200], single.tau) and np.array_equal(ds.q[:200], single.q)
    assert not np.allclose(ds.q[200], ds.q[0])
    with pytest.raises(NircError, match="episodes"):
        collect_dataset("icub", 600, progress=False, episodes=7)


def test_without_ray_a_clear_message_and_the_pool(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray → ImportError
    with pytest.raises(NircError, match=r"pip install 'nirc\[cluster\]'"):
        require_ray("--cluster 10.0.0.1:6379")
    assert choose_backend("auto", 2, None) == "pool"
    assert choose_backend("auto", 1, None) == "inline"
    with pytest.raises(NircError, match="cluster"):
        TaskRunner(abs, cluster="127.0.0.1:6379").__enter__()


def test_cluster_address_where_nothing_listens():
    pytest.importorskip("ray")
    with pytest.raises(NircError, match="no Ray head answers"):
        with TaskRunner(abs, cluster="127.0.0.1:1"):
            pass
    with pytest.raises(NircError, match="HOST:PORT"):
        with TaskRunner(abs, cluster="nonsense"):
            pass


def _cluster_unavailable() -> str | None:
    if os.geteuid() != 0:
        return "needs root for a loopback-only network namespace (unshare --net)"
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"needs {tool}"
    try:
        require_ray("the cluster test")
    except NircError as e:
        return str(e)
    return None


CLUSTER_SCRIPT = r"""
set -u
ip link set lo up
setsid "$RAY" start --head --block --port "$PORT" --num-cpus 2 --node-ip-address 127.0.0.1 \
    --disable-usage-stats --include-dashboard=false > "$WORK/ray.log" 2>&1 & rp=$!
trap 'kill -- -$rp 2>/dev/null; sleep 2; kill -9 -- -$rp 2>/dev/null' EXIT
for i in $(seq 120); do
    "$PY" -c "import ray; ray.init(address='127.0.0.1:$PORT', _node_ip_address='127.0.0.1', \
        logging_level='ERROR')" > /dev/null 2>&1 && break
    sleep 0.5
done
"$PY" "$WORK/driver.py" "127.0.0.1:$PORT"
"""

DRIVER = (
    SETUP
    + r"""
import hashlib, json, os, signal, sys
from pathlib import Path
import ray
from models.pso import evaluate_particle, pso_search
from nirc.dataset import save_dataset

address, work = sys.argv[1], Path(os.environ["WORK"])
marker = work / "killed-worker"

def kill_worker_once(ds, base, pos, seed, iteration, index):
    # the first try of particle 1 in iteration 0 kills its own worker process
    if iteration == 0 and index == 1 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os.kill(os.getpid(), signal.SIGKILL)
    return evaluate_particle(ds, base, pos, seed, iteration, index)

def outcome(cfg, hist):
    return {"best_so_far": hist["best_so_far"], "costs": hist["costs"], "best_liquid": hist["best_liquid"],
            "best_seed": hist["best_seed"], "liquid_seed": cfg.liquid.seed, "backend": hist["backend"]}

out = {}
ray.init(address=address, _node_ip_address="127.0.0.1", logging_level="ERROR")
out["nodes"] = [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]]
out["cpus"] = ray.cluster_resources().get("CPU")
out["driver_pid"] = os.getpid()
# the searches and the data below reuse this connection (as a user's own ray.init would be)
out["plain"] = outcome(*pso_search(ds, base, cluster=address, **SEARCH))
out["killed"] = outcome(*pso_search(ds, base, cluster=address, evaluate=kill_worker_once, **SEARCH))
out["killed_pid"] = int(marker.read_text()) if marker.exists() else None
p = work / "data.npz"
save_dataset(collect_dataset("icub", 600, progress=False, episodes=3, cluster=address), p)
out["data_sha256"] = hashlib.sha256(p.read_bytes()).hexdigest()
(work / "out.json").write_text(json.dumps(out))
"""
)


@pytest.fixture(scope="module")
def cluster_run(tmp_path_factory):
    why = _cluster_unavailable()
    if why:
        pytest.skip(why)
    work = tmp_path_factory.mktemp("ray-cluster")
    (work / "driver.py").write_text(DRIVER)
    env = {
        **_env(),
        "WORK": str(work),
        "PY": sys.executable,
        "RAY": str(Path(sys.executable).parent / "ray"),
        "PORT": str(20000 + os.getpid() % 20000),
    }
    # net: loopback only; pid: every process started inside dies with the namespace
    cmd = ["unshare", "--net", "--pid", "--fork", "--mount-proc", "bash", "-c", CLUSTER_SCRIPT]
    p = subprocess.Popen(
        cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True
    )
    try:
        log, _ = p.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        log, _ = p.communicate()
        pytest.fail("the cluster run timed out:\n" + log[-3000:])
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    out = work / "out.json"
    assert p.returncode == 0 and out.exists(), f"cluster run failed (rc {p.returncode}):\n{log[-3000:]}"
    return json.loads(out.read_text())


def test_cluster_search_equals_single_process(cluster_run, reference):
    assert cluster_run["nodes"] == ["127.0.0.1"] and cluster_run["cpus"] == 2
    got = dict(cluster_run["plain"])
    assert got.pop("backend") == "ray"
    assert got == reference


def test_cluster_killed_worker_is_retried(cluster_run, reference):
    pid = cluster_run["killed_pid"]
    assert pid is not None and pid != cluster_run["driver_pid"]  # a worker died, not the driver
    got = dict(cluster_run["killed"])
    got.pop("backend")
    assert got == reference


def test_cluster_data_is_byte_identical(cluster_run):
    assert cluster_run["data_sha256"] == hashlib.sha256(_dataset_bytes(workers=1)).hexdigest()


def test_pso_curve_figure(tmp_path):
    from models.pso import plot_curve

    hist = {"particles": 2, "best_so_far": [0.3, 0.1], "costs": [[0.3, 0.5], [0.1, 0.4]]}
    path = plot_curve(hist, tmp_path / "m.pso.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 1000
