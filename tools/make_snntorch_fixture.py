"""Regenerate tests/data/snntorch_rsynaptic.{nir,_raster.npz}: an snnTorch export and snnTorch's own spikes.

The network is ``nn.Linear(10, 16)`` (with bias) + ``snn.RSynaptic(alpha=0.85, beta=0.9,
reset_mechanism="zero", all_to_all=True, linear_features=16)`` (recurrent weights and bias),
seeded, float32 (snnTorch's spikes are float32 whatever the module dtype). snnTorch runs it step
by step on a seeded 0/1 raster of 300 steps; the NIR file is what ``snntorch.export_to_nir``
writes (needs ``nirtorch``; without it the recurrent layer is written by snnTorch's own
``_extract_snntorch_module`` as the nested subgraph that export embeds, and the npz says so).

The npz holds ``input`` (uint8 [steps, 10]), ``spikes`` (bool [steps, 16], snnTorch's),
``nir_bytes`` (the .nir file, so the test does not depend on the .nir being present) and
``meta`` (JSON: versions, seed, parameters, export form).

    python tools/make_snntorch_fixture.py [--out-dir tests/data] [--seed 0]
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import tempfile
import types
from pathlib import Path

import nir
import numpy as np
import torch

N_IN, N, STEPS = 10, 16, 300
ALPHA, BETA = 0.85, 0.9
INPUT_RATE = 0.3
NAME = "snntorch_rsynaptic"


def snntorch_exporter():
    """``(export_to_nir or None, _extract_snntorch_module)`` from snnTorch.

    ``snntorch.export_nir`` imports ``nirtorch`` at module level, but only ``export_to_nir``
    uses it; without nirtorch a stand-in module lets the per-layer converter load.
    """
    try:
        import nirtorch  # noqa: F401
        from snntorch.export_nir import _extract_snntorch_module, export_to_nir

        return export_to_nir, _extract_snntorch_module
    except ImportError:
        stub = types.ModuleType("nirtorch")
        had = "nirtorch" in sys.modules
        sys.modules.setdefault("nirtorch", stub)
        try:
            mod = importlib.import_module("snntorch.export_nir")
        finally:
            if not had and sys.modules.get("nirtorch") is stub:
                del sys.modules["nirtorch"]
        return None, mod._extract_snntorch_module


class Net(torch.nn.Module):
    """Linear + RSynaptic(zero reset); forward returns (spk, syn, mem)."""

    def __init__(self) -> None:
        super().__init__()
        import snntorch as snn

        self.fc = torch.nn.Linear(N_IN, N)
        self.lif = snn.RSynaptic(
            alpha=ALPHA, beta=BETA, reset_mechanism="zero", all_to_all=True, linear_features=N
        )

    def forward(self, x, spk=None, syn=None, mem=None):
        return self.lif(self.fc(x), spk, syn, mem)


def build(seed: int = 0) -> tuple[Net, np.ndarray]:
    """The seeded network (input weights scaled up and biased so that neurons fire often) and raster."""
    torch.manual_seed(seed)
    net = Net()
    with torch.no_grad():
        net.fc.weight.mul_(1.5)
        net.fc.bias.add_(0.05)
    x = (torch.rand(STEPS, N_IN) < INPUT_RATE).to(torch.uint8).numpy()
    return net, x


def run_snntorch(net: Net, x: np.ndarray) -> np.ndarray:
    """snnTorch's own spike raster, bool [steps, N], stepping the module one row at a time."""
    spk = syn = mem = torch.zeros(N)
    out = []
    with torch.no_grad():
        for row in torch.as_tensor(x, dtype=torch.float32):
            spk, syn, mem = net(row, spk, syn, mem)
            out.append(spk.numpy() > 0)
    return np.array(out)


def export(net: Net, nested: bool = False) -> tuple[nir.NIRGraph, str]:
    """(NIR graph, form): ``export_to_nir`` when nirtorch is there and ``nested`` is False, else the
    nested form, the RSynaptic subgraph from snnTorch's converter embedded as one node."""
    export_to_nir, extract = snntorch_exporter()
    if export_to_nir is not None and not nested:
        return export_to_nir(net, torch.zeros(N_IN)), "export_to_nir"
    nodes = {
        "input": nir.Input(input_type=np.array([N_IN])),
        "fc": extract(net.fc),
        "lif": extract(net.lif),
        "output": nir.Output(output_type=np.array([N])),
    }
    edges = [("input", "fc"), ("fc", "lif"), ("lif", "output")]
    return nir.NIRGraph(nodes=nodes, edges=edges), "nested (_extract_snntorch_module)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default=str(Path(__file__).resolve().parents[1] / "tests" / "data"))
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    import snntorch

    net, x = build(a.seed)
    spikes = run_snntorch(net, x)
    graph, form = export(net)
    out = Path(a.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=".nir", dir=out)
    os.close(fd)
    try:
        nir.write(tmp, graph)
        data = np.frombuffer(Path(tmp).read_bytes(), dtype=np.uint8)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out / f"{NAME}.nir")
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    try:
        import nirtorch

        nirtorch_version = getattr(nirtorch, "__version__", "?")
    except ImportError:
        nirtorch_version = None
    meta = {
        "seed": a.seed,
        "n_in": N_IN,
        "n": N,
        "steps": STEPS,
        "alpha": ALPHA,
        "beta": BETA,
        "input_rate": INPUT_RATE,
        "form": form,
        "snntorch": snntorch.__version__,
        "nir": nir.version,
        "nirtorch": nirtorch_version,
        "torch": torch.__version__,
        "offset": "nirc spikes at t+1 = snnTorch spikes at t",
    }
    npz = out / f"{NAME}_raster.npz"
    fd, tmp = tempfile.mkstemp(suffix=".npz", dir=out)
    os.close(fd)
    try:
        np.savez_compressed(tmp, input=x, spikes=spikes, nir_bytes=data, meta=np.array(json.dumps(meta)))
        os.chmod(tmp, 0o644)
        os.replace(tmp, npz)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    print(
        f"wrote {out / (NAME + '.nir')} ({form}) and {npz}: {int(spikes.sum())} snnTorch spikes "
        f"in {STEPS} steps x {N} neurons"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
