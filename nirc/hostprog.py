"""Host-side program and event accounting shared by every executor (read from an artifact).

The encoder, the spike-count window and the float readout run on the chip's host; every
backend uses these same objects, so backends differ only in how the spiking part is computed
(and, on fixed point, in the int8 readout).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nirc.artifact import Artifact
from nirc.encoding import Encoder, encoder_from_config, episode_slices
from nirc.errors import NircError
from nirc.readout import ReadoutSpec, mlp_macs


@dataclass
class HostSide:
    encoder: Encoder
    readout: ReadoutSpec
    x_mean: np.ndarray
    x_std: np.ndarray
    dof: int
    steps: int
    window: str
    macs_per_sample: int
    # per-sample sums of the last raster :meth:`encode` produced ([N, channels]): the skip path's
    # input counts (nirc.readout.readout_features), taken from what the host sent to the cores
    last_input_counts: np.ndarray | None = None

    @property
    def features(self) -> str:
        return self.readout.features

    def encode(self, x_raw: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x_raw, dtype=np.float64))
        if x.shape[1] != len(self.x_mean):
            raise NircError(
                f"the model expects {len(self.x_mean)} state values per sample (q, q̇, q̈ for "
                f"{self.dof} joints), got {x.shape[1]}"
            )
        raster = self.encoder.encode((x - self.x_mean) / self.x_std)
        self.last_input_counts = input_counts(raster, self.steps)
        return raster


def input_counts(raster: np.ndarray, steps: int) -> np.ndarray:
    """Per-sample sums [N, channels] of a raster [N·T, channels]."""
    r = np.asarray(raster)
    return r.reshape(-1, int(steps), r.shape[-1]).sum(-2).astype(np.float64)


def host_side(art: Artifact) -> HostSide:
    h = art.manifest.get("host")
    if not h:
        raise NircError(
            f"{art.path}: artifact has no host program (compiled from a bare .nir graph?); "
            "it can run rasters (`nirc sim`) but not control samples"
        )
    spec = ReadoutSpec.from_host(h, lambda name: art.array(f"host/{name}"))
    theta = art.array("host/theta")
    steps = int(art.manifest["steps_per_sample"])
    stored = {"theta": theta, **dict(h.get("encoder_params") or {})}
    for k in h.get("encoder_arrays") or ():
        stored[k] = art.array(f"host/encoder/{k}")
    enc = encoder_from_config({**h, "steps": steps}, len(theta), stored)
    return HostSide(
        enc,
        spec,
        art.array("host/x_mean"),
        art.array("host/x_std"),
        int(h["dof"]),
        steps,
        h["window_population"],
        mlp_macs(spec.layers),
    )


def fanout(art: Artifact, src: str) -> np.ndarray:
    """Synaptic operations per spike of each neuron/channel of ``src`` (nonzero outgoing weights)."""
    size = (
        art.manifest["inputs"][src]["size"]
        if src in art.manifest["inputs"]
        else art.manifest["populations"][src]["size"]
    )
    f = np.zeros(size, dtype=np.int64)
    for c in art.connection_names():
        if art.string(f"connections/{c}/src") == src:
            f += np.count_nonzero(art.array(f"connections/{c}/weight"), axis=0)
    return f


def hop_costs(art: Artifact, src: str) -> tuple[np.ndarray, np.ndarray]:
    """Mesh hops (east-west, north-south) per spike of each neuron of population ``src``: one
    message to every distinct other core holding one of its targets."""
    n = art.manifest["populations"][src]["size"]
    ew, ns = np.zeros(n, dtype=np.int64), np.zeros(n, dtype=np.int64)
    cores = art.manifest.get("cores")
    core_key = f"populations/{src}/core"
    if not cores or core_key not in art.arrays:
        return ew, ns
    pos = np.asarray(cores["positions"], dtype=np.int64)
    src_core = art.arrays[core_key]
    for c in art.connection_names():
        if art.string(f"connections/{c}/src") != src:
            continue
        dst = art.string(f"connections/{c}/dst")
        dst_core = art.arrays.get(f"populations/{dst}/core")
        if dst_core is None:
            continue
        nz = art.array(f"connections/{c}/weight") != 0
        for j in range(n):
            t = np.unique(dst_core[nz[:, j]])
            t = t[t != src_core[j]]
            ew[j] += np.abs(pos[t, 0] - pos[src_core[j], 0]).sum()
            ns[j] += np.abs(pos[t, 1] - pos[src_core[j], 1]).sum()
    return ew, ns


def check_raster(raster: np.ndarray, width: int, kind: str, where: str) -> np.ndarray:
    r = np.asarray(raster)
    if r.ndim != 2 or r.shape[1] != width:
        raise NircError(f"{where}: input raster has shape {r.shape}, expected [steps, {width}]")
    if kind == "spikes":
        if r.dtype == bool:
            return r.astype(np.uint8)
        if not np.all((r == 0) | (r == 1)):
            bad = r[(r != 0) & (r != 1)].flat[0]
            raise NircError(f"{where}: input raster must hold only 0 and 1, found {bad}")
    elif not np.all(np.isfinite(r)):
        raise NircError(f"{where}: input raster has non-finite values")
    return r


class ControlSampleMixin:
    """``step`` and ``run_dataset`` of the executor interface, written once.

    The executor provides ``art``, ``host`` (a :class:`HostSide` or None), ``counters``,
    ``reset()`` and ``counts_for(x_raw) -> [N, n]`` (the spiking part); it may override
    ``readout`` and ``macs_per_sample`` (fixed point runs the int8 program).
    """

    def _need_host(self) -> HostSide:
        if self.host is None:
            raise NircError(f"{self.art.path}: artifact has no host program; only `nirc sim` can run it")
        return self.host

    def readout(
        self, counts: np.ndarray, prev_tau: np.ndarray, input_counts: np.ndarray | None = None
    ) -> np.ndarray:
        """Counts [N, n], previous torque [N, dof] (and, for skip features, the input channels'
        counts [N, channels]) → torque [N, dof]."""
        return self._need_host().readout(counts, prev_tau, input_counts)

    def _input_counts(self, h: HostSide) -> np.ndarray | None:
        """The input counts of the samples ``counts_for`` just ran, when the readout uses them."""
        return h.last_input_counts if h.features != "liquid" else None

    @property
    def macs_per_sample(self) -> int:
        return self._need_host().macs_per_sample

    def step(self, x: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        """One control sample: raw x [3·dof] and previous torque [dof] → torque [dof]."""
        h = self._need_host()
        counts = self.counts_for(np.asarray(x, dtype=np.float64)[None])
        inp = self._input_counts(h)
        self.counters.samples += 1
        self.counters.host_macs += self.macs_per_sample
        return self.readout(counts, np.asarray(prev_tau, dtype=np.float64)[None], inp)[0]

    def run_dataset(
        self, x: np.ndarray, prev_tau: np.ndarray, episode: np.ndarray | None = None
    ) -> np.ndarray:
        """Teacher-forced torque [N, dof]; the state and the encoder restart at every episode."""
        h = self._need_host()
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        episode = np.zeros(len(x), dtype=np.int64) if episode is None else np.asarray(episode)
        if episode.shape != (len(x),):
            raise NircError(f"episode has shape {episode.shape}, expected ({len(x)},)")
        counts = np.zeros((len(x), int(self.art.manifest["populations"][h.window]["size"])))
        inp = np.zeros((len(x), h.encoder.channels)) if h.features != "liquid" else None
        for s, e in episode_slices(episode):
            self.reset()
            counts[s:e] = self.counts_for(x[s:e])
            if inp is not None:
                inp[s:e] = h.last_input_counts
        self.counters.samples += len(x)
        self.counters.host_macs += self.macs_per_sample * len(x)
        return self.readout(counts, np.asarray(prev_tau, dtype=np.float64), inp)
