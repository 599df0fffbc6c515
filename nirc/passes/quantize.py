"""quantize: float LIF populations and weights (DESIGN §2) → Loihi-1 integers (DESIGN §3).

Correspondence, for a population of membrane scale s (float units → integer units)::

    δ_i = (du + 1)/4096          δ_v = dv/4096
    u ≈ i·s                      v ≈ v·s
    W·2^(e+6) ≈ w·s              (weight mantissa W, connection exponent e)
    vth·2^6 ≈ θ_v·s              bias_mant·2^bias_exp ≈ b·s

so that the integer core computes the float equations up to rounding. One scale per
population is shared by every weight feeding it (input and recurrent), its bias and its
threshold. It is the largest scale that

* keeps u and v inside their 24-bit registers over the calibration range with ``headroom``
  (|i|·s·headroom ≤ 2^23, max(|v|, θ)·s·headroom ≤ 2^23 − 1, from a float calibration run),
* keeps the threshold and bias mantissas in range (vth ≤ 2^17 − 1, |bias| ≤ 4095·2^7),
* keeps every incoming weight representable with the largest exponent (|w|·s/2^6 ≤ 255·2^7),

because a larger scale makes the integer rounding of u and v relatively smaller. Each
connection then takes the smallest exponent e ∈ [−8, 7] that fits its largest weight in the
mantissa range of its sign mode (mixed: even in [−256, 254]; excitatory [0, 255]; inhibitory
[−255, 0]), i.e. it uses the mantissa range as fully as possible.

Pure numpy; no backend imports. :func:`quantize` is the function, :class:`Quantize` the
compiler pass around it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from nirc.errors import NircError
from nirc.ir import Graph
from nirc.loihi1 import (
    ACT_SHIFT,
    BIAS_EXP_MAX,
    BIAS_MANT_RANGE,
    DECAY_UNITY,
    EXP_RANGE,
    MIN_DECAY_I,
    U_WRAP,
    V_LIMIT,
    VTH_MAX,
    VTH_SHIFT,
    WEIGHT_RANGES,
    sign_mode,
)
from nirc.passes.base import CompileContext
from nirc.sparse import issparse, scipy_sparse

# a decay rounded by more than this (relative) earns a warning
DECAY_WARN = 0.01
# a threshold mantissa this small means the threshold is resolved coarsely
VTH_COARSE = 64


@dataclass
class QuantPopulation:
    """Integer parameters of one population (int64 arrays, one value per neuron)."""

    name: str
    du: np.ndarray
    dv: np.ndarray
    vth: np.ndarray
    bias_mant: np.ndarray
    bias_exp: np.ndarray
    refractory: int
    scale: float

    def params(self) -> dict[str, np.ndarray]:
        return {
            "du": self.du,
            "dv": self.dv,
            "vth": self.vth,
            "bias_mant": self.bias_mant,
            "bias_exp": self.bias_exp,
        }


@dataclass
class QuantConnection:
    """Integer weights of one connection: mantissas [dst, src], exponent, always-on bias mantissas."""

    name: str
    src: str
    dst: str
    mantissa: np.ndarray
    exp: int
    bias_mantissa: np.ndarray | None
    sign_mode: str


@dataclass
class QuantizedNetwork:
    populations: dict[str, QuantPopulation]
    connections: dict[str, QuantConnection]


# ------------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------------


def _vec(x: Any, size: int) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    return np.full(size, float(a)) if a.ndim == 0 else a.reshape(-1)


def _first_bad(values: np.ndarray, bad: np.ndarray) -> str:
    i = int(np.flatnonzero(bad)[0])
    more = f" ({int(bad.sum())} neurons)" if bad.sum() > 1 else ""
    return f"{values[i]:.6g} at neuron {i}{more}"


def _rel_rms(approx: np.ndarray, exact: np.ndarray) -> float:
    norm = float(np.sqrt(np.mean(np.square(exact)))) if exact.size else 0.0
    if norm == 0.0:
        return 0.0 if not np.any(approx) else float("inf")
    return float(np.sqrt(np.mean(np.square(approx - exact))) / norm)


def _calibration_entry(calibration: Mapping[str, Any], pop: str) -> tuple[float, float, int]:
    """(max |i|, max |v|, spike count) of a population's float calibration run."""
    if pop not in calibration:
        raise NircError(
            f"quantize: the calibration has no entry for population {pop} (run the calibrate pass first)"
        )
    c = calibration[pop]
    try:
        max_i, max_v = float(c["max_abs_i"]), float(c["max_abs_v"])
    except KeyError as e:
        raise NircError(f"quantize: calibration of population {pop} lacks {e.args[0]}") from None
    if "spike_counts" in c:
        spikes = int(np.sum(c["spike_counts"]))
    else:
        spikes = int(np.sum(c.get("spikes", 0)))
    if not (math.isfinite(max_i) and math.isfinite(max_v)):
        raise NircError(
            f"quantize: calibration of population {pop} diverged (max |i| = {max_i}, max |v| = {max_v})"
        )
    return abs(max_i), abs(max_v), spikes


# ------------------------------------------------------------------------------------------------
# per-quantity quantizers
# ------------------------------------------------------------------------------------------------


def quantize_decays(
    name: str, delta_i: np.ndarray, delta_v: np.ndarray, warnings: list[str]
) -> tuple[np.ndarray, np.ndarray, dict[str, dict[str, float]]]:
    """``du = round(4096·δ_i) − 1``, ``dv = round(4096·δ_v)`` with their range checks."""
    owner = f"population {name}"
    lo_i = MIN_DECAY_I
    bad = ~((delta_i >= lo_i * (1 - 1e-9)) & (delta_i <= 1 + 1e-12))
    if bad.any():
        raise NircError(
            f"{owner}: delta_i ({_first_bad(delta_i, bad)}) outside the representable range "
            f"[1/4096, 1] (du = 4096·delta_i − 1 must lie in [0, 4095])"
        )
    bad = ~((delta_v >= 0) & (delta_v <= 1 + 1e-12))
    if bad.any():
        raise NircError(f"{owner}: delta_v ({_first_bad(delta_v, bad)}) outside the range [0, 1]")
    du = np.clip(np.rint(delta_i * DECAY_UNITY) - 1, 0, DECAY_UNITY - 1).astype(np.int64)
    dv_raw = np.rint(delta_v * DECAY_UNITY)
    if np.any(dv_raw > DECAY_UNITY - 1):
        k = int(np.sum(dv_raw > DECAY_UNITY - 1))
        warnings.append(
            f"{owner}: delta_v = 1 (no voltage memory) is not representable (dv ≤ 4095); "
            f"{k} neuron(s) keep 1/4096 of v per step"
        )
    dv = np.clip(dv_raw, 0, DECAY_UNITY - 1).astype(np.int64)
    qi = (du + 1) / DECAY_UNITY
    qv = dv / DECAY_UNITY
    err_i = np.abs(qi - delta_i) / delta_i
    err_v = np.abs(qv - delta_v) / np.maximum(delta_v, lo_i)
    for q, err, d in (("delta_i", err_i, delta_i), ("delta_v", err_v, delta_v)):
        if err.max(initial=0) > DECAY_WARN:
            j = int(np.argmax(err))
            got = qi[j] if q == "delta_i" else qv[j]
            warnings.append(
                f"{owner}: {q} {d[j]:.6g} is not representable in steps of 1/4096; "
                f"using {got:.6g} ({100 * err[j]:.1f}% off)"
            )
    rep = {
        "du": {"rel_rms": _rel_rms(qi, delta_i), "max_rel_error": float(err_i.max(initial=0)), "clipped": 0},
        "dv": {
            "rel_rms": _rel_rms(qv, delta_v),
            "max_rel_error": float(err_v.max(initial=0)),
            "clipped": int(np.sum(dv_raw > DECAY_UNITY - 1)),
        },
    }
    return du, dv, rep


def quantize_bias(values: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Integers ``values`` (already × scale) → (mantissa, exponent ∈ [0, 7]) per element, the
    smallest exponent that fits the mantissa in [−4096, 4095]; returns the clip count too."""
    lo, hi = BIAS_MANT_RANGE
    mag = np.abs(values)
    with np.errstate(divide="ignore"):
        e = np.where(mag > hi, np.ceil(np.log2(np.maximum(mag, 1) / hi)), 0)
    e = np.clip(e, 0, BIAS_EXP_MAX).astype(np.int64)
    mant = np.rint(values / 2.0**e)
    # rounding can still reach 4096 (e.g. 4095.6): one exponent more
    over = ((mant > hi) | (mant < lo)) & (e < BIAS_EXP_MAX)
    e = np.where(over, e + 1, e)
    mant = np.rint(values / 2.0**e)
    clipped = int(np.sum((mant > hi) | (mant < lo)))
    return np.clip(mant, lo, hi).astype(np.int64), e, clipped


def quantize_weights(
    name: str, weight: np.ndarray, bias: np.ndarray | None, scale: float
) -> tuple[np.ndarray, int, np.ndarray | None, str, dict[str, Any]]:
    """Float weights [dst, src] (and always-on bias [dst]) of a connection into a population of
    scale ``scale`` → (mantissas, exponent, bias mantissas, sign mode, report).

    ``W = round(w·s / 2^(e+6))`` (mixed sign: ``2·round(w·s / 2^(e+7))``, the even mantissas of
    Loihi 1), with the smallest exponent that fits the largest |w| in the sign mode's range.
    """
    if issparse(weight):  # the stored values alone: zeros stay zeros, the pattern is kept
        csr = weight.tocsr()
        w_int, exp, b_int, mode, rep = quantize_weights(name, csr.data.reshape(1, -1), bias, scale)
        mant = scipy_sparse().csr_matrix((w_int.ravel(), csr.indices, csr.indptr), shape=csr.shape)
        mant.eliminate_zeros()
        return mant, exp, b_int, mode, rep
    mode = sign_mode(weight, bias)
    lo, hi = WEIGHT_RANGES[mode]
    x = weight * (scale / 2**ACT_SHIFT)  # the mantissa·2^e the integer core should see
    xb = None if bias is None else bias * (scale / 2**ACT_SHIFT)
    allx = x.ravel() if xb is None else np.concatenate([x.ravel(), xb])
    pos = float(allx.max(initial=0.0))
    neg = float(-allx.min(initial=0.0))
    need = max(pos / hi if hi > 0 else 0.0, neg / -lo if lo < 0 else 0.0)
    exp_raw = math.ceil(math.log2(need)) if need > 0 else 0
    exp = int(np.clip(exp_raw, *EXP_RANGE))
    step = 2.0**exp
    granule = 2 if mode == "mixed" else 1  # mixed-sign mantissas are even

    def mantissas(v: np.ndarray) -> tuple[np.ndarray, int]:
        m = np.rint(v / (granule * step)) * granule
        clipped = int(np.sum((m < lo) | (m > hi)))
        return np.clip(m, lo, hi).astype(np.int64), clipped

    w_int, clipped = mantissas(x)
    b_int, b_clipped = (None, 0) if xb is None else mantissas(xb)
    # a mixed-sign connection whose positive (or negative) weights all rounded to zero is, as
    # integers, single-signed: its range then excludes −256
    got = sign_mode(w_int, b_int)
    if got != mode:
        glo, ghi = WEIGHT_RANGES[got]
        clipped += int(np.sum((w_int < glo) | (w_int > ghi)))
        w_int = np.clip(w_int, glo, ghi)
        if b_int is not None:
            b_clipped += int(np.sum((b_int < glo) | (b_int > ghi)))
            b_int = np.clip(b_int, glo, ghi)
    back = w_int * (step * 2**ACT_SHIFT / scale)
    nz = weight != 0
    rep: dict[str, Any] = {
        "scale": float(scale),
        "exp": exp,
        "sign_mode": mode,
        "clipped": clipped,
        "rel_rms": _rel_rms(back[nz], weight[nz]),
        "zeroed": int(np.sum(nz & (w_int == 0))),
        "nonzero": int(nz.sum()),
        "mantissa_max_abs": int(np.abs(w_int).max(initial=0)),
        "exp_unclamped": int(exp_raw),
    }
    if b_int is not None:
        rep["bias_rel_rms"] = _rel_rms(b_int * (step * 2**ACT_SHIFT / scale), bias)
        rep["bias_clipped"] = b_clipped
    return w_int, exp, b_int, mode, rep


def _float_weight(w):
    """float64 weights, kept sparse (CSR) when they are."""
    return w.tocsr().astype(np.float64) if issparse(w) else np.asarray(w, dtype=np.float64)


Incoming = list[tuple[str, np.ndarray, np.ndarray | None]]  # (connection name, weight [dst, src], bias [dst])


def choose_scale(
    theta: np.ndarray,
    bias: np.ndarray,
    incoming: Incoming,
    max_abs_i: float,
    max_abs_v: float,
    headroom: float,
) -> tuple[float, str]:
    """The largest membrane scale every constraint of the module docstring allows, and which
    constraint set it."""
    limits: dict[str, float] = {}
    if max_abs_i > 0:
        limits["u range (calibration max |i|)"] = U_WRAP / (headroom * max_abs_i)
    v_extent = max(max_abs_v, float(theta.max(initial=0.0)))
    if v_extent > 0:
        limits["v range (calibration max |v|)"] = V_LIMIT / (headroom * v_extent)
    if theta.max(initial=0.0) > 0:
        limits["threshold mantissa"] = VTH_MAX * 2**VTH_SHIFT / float(theta.max())
    b_pos, b_neg = float(bias.max(initial=0.0)), float(-bias.min(initial=0.0))
    if b_pos > 0:
        limits["bias mantissa"] = BIAS_MANT_RANGE[1] * 2**BIAS_EXP_MAX / b_pos
    if b_neg > 0:
        limits["bias mantissa"] = min(
            limits.get("bias mantissa", math.inf), -BIAS_MANT_RANGE[0] * 2**BIAS_EXP_MAX / b_neg
        )
    top = 2 ** (EXP_RANGE[1] + ACT_SHIFT)
    for cname, w, b in incoming:
        lo, hi = WEIGHT_RANGES[sign_mode(w, b)]
        flat = w.data if issparse(w) else w.ravel()
        vals = flat if b is None else np.concatenate([flat, b])
        wp, wn = float(vals.max(initial=0.0)), float(-vals.min(initial=0.0))
        lim = min(hi * top / wp if wp > 0 else math.inf, -lo * top / wn if wn > 0 else math.inf)
        if math.isfinite(lim):
            limits[f"weights of {cname}"] = lim
    if not limits:
        return 1.0, "nothing (silent population without weights, bias or threshold)"
    which = min(limits, key=limits.get)
    return float(limits[which]), which


# ------------------------------------------------------------------------------------------------
# the function and the pass
# ------------------------------------------------------------------------------------------------


def quantize(
    populations: Mapping[str, Any],
    connections: Mapping[str, Any],
    calibration: Mapping[str, Any],
    headroom: float = 2.0,
) -> tuple[QuantizedNetwork, dict[str, Any]]:
    """Quantize float populations and connections (objects with the attributes of
    :class:`nirc.ir.Population` / :class:`nirc.ir.Connection`) with ``calibration[P]`` =
    ``{"max_abs_i", "max_abs_v", "spike_counts" or "spikes"}`` from a float run.

    Returns the integer network and a report: per population the scale and what limited it,
    per tensor (``P/du``, ``P/dv``, ``P/vth``, ``P/bias``, ``C/weight``, ``C/bias``) the scale,
    exponent, clip count and relative RMS error, and a list of ``warnings``.
    """
    if not (math.isfinite(headroom) and headroom >= 1):
        raise NircError(f"quantize: headroom must be ≥ 1, got {headroom}")
    warnings: list[str] = []
    tensors: dict[str, dict[str, Any]] = {}
    pops_rep: dict[str, dict[str, Any]] = {}
    qpops: dict[str, QuantPopulation] = {}
    qconns: dict[str, QuantConnection] = {}
    for name, p in populations.items():
        size = int(p.size)
        spiking = getattr(p, "kind", "lif") == "lif"
        # a non-spiking (li) population has no threshold: nothing to represent, vth stays 0
        theta = _vec(p.v_th, size) if spiking else np.zeros(size)
        bias = _vec(p.bias, size)
        delta_i, delta_v = _vec(p.delta_i, size), _vec(p.delta_v, size)
        for q, arr in (("delta_i", delta_i), ("delta_v", delta_v), ("v_th", theta), ("bias", bias)):
            if not np.all(np.isfinite(arr)):
                raise NircError(f"population {name}: {q} contains non-finite values")
        if np.any(theta < 0):
            raise NircError(
                f"population {name}: threshold v_th ({_first_bad(theta, theta < 0)}) is "
                "negative; the fixed-point threshold vth·2^6 must be ≥ 0"
            )
        max_i, max_v, spikes = _calibration_entry(calibration, name)
        if spikes == 0 and spiking:
            warnings.append(
                f"population {name}: the calibration run produced no spikes; its scale rests on "
                "the observed ranges only and the spiking behaviour is untested"
            )
        incoming = [
            (
                cn,
                _float_weight(c.weight),
                None if c.bias is None else np.asarray(c.bias, dtype=np.float64),
            )
            for cn, c in connections.items()
            if c.dst == name
        ]
        scale, limited_by = choose_scale(theta, bias, incoming, max_i, max_v, headroom)
        du, dv, drep = quantize_decays(name, delta_i, delta_v, warnings)
        vth_raw = np.rint(theta * scale / 2**VTH_SHIFT)
        vth_clipped = int(np.sum(vth_raw > VTH_MAX))
        vth = np.clip(vth_raw, 0, VTH_MAX).astype(np.int64)
        positive = theta > 0
        if positive.any() and vth[positive].min() < VTH_COARSE:
            warnings.append(
                f"population {name}: threshold mantissa {int(vth[positive].min())} is coarse "
                f"(scale {scale:.4g} limited by {limited_by}); thresholds round by up to "
                f"{100 * 0.5 / max(1, int(vth[positive].min())):.1f}%"
            )
        bias_mant, bias_exp, bias_clipped = quantize_bias(bias * scale)
        qpops[name] = QuantPopulation(name, du, dv, vth, bias_mant, bias_exp, int(p.refractory), scale)
        pops_rep[name] = {
            "scale": scale,
            "limited_by": limited_by,
            "headroom": headroom,
            "calibration": {"max_abs_i": max_i, "max_abs_v": max_v, "spikes": spikes},
            "u_peak_expected": max_i * scale,
            "v_peak_expected": max_v * scale,
        }
        tensors[f"{name}/du"] = {"scale": float(DECAY_UNITY), **drep["du"]}
        tensors[f"{name}/dv"] = {"scale": float(DECAY_UNITY), **drep["dv"]}
        tensors[f"{name}/vth"] = {
            "scale": scale,
            "exp": VTH_SHIFT,
            "clipped": vth_clipped,
            "rel_rms": _rel_rms(vth * 2**VTH_SHIFT / scale, theta),
        }
        tensors[f"{name}/bias"] = {
            "scale": scale,
            "exp": int(bias_exp.max(initial=0)),
            "clipped": bias_clipped,
            "rel_rms": _rel_rms(bias_mant * 2.0**bias_exp / scale, bias),
        }
        for q in ("vth", "bias"):
            k = tensors[f"{name}/{q}"]["clipped"]
            if k:
                warnings.append(f"population {name}: {k} {q} value(s) clipped to the mantissa range")
    for cname, c in connections.items():
        if c.dst not in qpops:
            raise NircError(f"connection {cname}: destination {c.dst!r} is not a population")
        scale = qpops[c.dst].scale
        w = _float_weight(c.weight)
        b = None if c.bias is None else np.asarray(c.bias, dtype=np.float64)
        if not np.all(np.isfinite(w.data if issparse(w) else w)) or (
            b is not None and not np.all(np.isfinite(b))
        ):
            raise NircError(f"connection {cname}: weights contain non-finite values")
        mant, exp, bmant, mode, rep = quantize_weights(cname, w, b, scale)
        qconns[cname] = QuantConnection(cname, c.src, c.dst, mant, exp, bmant, mode)
        tensors[f"{cname}/weight"] = {k: v for k, v in rep.items() if not k.startswith("bias_")}
        if bmant is not None:
            tensors[f"{cname}/bias"] = {
                "scale": rep["scale"],
                "exp": exp,
                "clipped": rep["bias_clipped"],
                "rel_rms": rep["bias_rel_rms"],
            }
        if rep["clipped"]:
            warnings.append(
                f"connection {cname}: {rep['clipped']} weight(s) clipped to the mantissa range "
                f"[{WEIGHT_RANGES[mode][0]}, {WEIGHT_RANGES[mode][1]}] at exponent {exp}"
            )
        if rep["zeroed"]:
            warnings.append(
                f"connection {cname}: {rep['zeroed']} of {rep['nonzero']} nonzero weights round "
                f"to 0 (exponent {exp}, scale {scale:.4g})"
            )
        if rep["exp_unclamped"] < EXP_RANGE[0] and rep["nonzero"]:
            warnings.append(
                f"connection {cname}: weights are small for the scale of {c.dst}; at the lowest "
                f"exponent (−8) the largest mantissa is only {rep['mantissa_max_abs']}"
            )
    report = {"headroom": headroom, "populations": pops_rep, "tensors": tensors, "warnings": warnings}
    return QuantizedNetwork(qpops, qconns), report


# samples at the start of the calibration run left out of the int8 readout's ranges
READOUT_WARMUP_SAMPLES = 16


def readout_calibration_inputs(graph: Graph, ctx: CompileContext, seed: int = 0) -> np.ndarray | None:
    """The readout inputs z0 the calibration run implies, for choosing int8 activation scales:
    spike counts of the window population per T-step sample (without the first
    :data:`READOUT_WARMUP_SAMPLES`, at most a quarter), normalized like the host does,
    and, with the previous-torque input, seeded standard-normal columns (the normalized torque;
    the calibration has no torques). None when there is no host program or no recorded spikes."""
    h = graph.host
    if h is None:
        return None
    cal = ctx.calibration.get(h.window_population, {})
    spikes = cal.get("spikes")
    if spikes is None:
        return None
    T = int(graph.discretization.steps_per_sample)
    spikes = np.asarray(spikes)
    samples = spikes.shape[0] // T
    if samples == 0:
        return None
    from nirc.readout import ReadoutSpec

    counts = spikes[: samples * T].reshape(samples, T, -1).sum(1)
    # the first samples of a run from rest are a transient no deployed step resembles: leave them out
    skip = min(READOUT_WARMUP_SAMPLES, samples // 4)
    spec = ReadoutSpec(
        h.layers,
        h.feat_mean,
        h.feat_std,
        h.tau_mean,
        h.tau_std,
        h.prev_torque,
        h.residual,
        h.delta_std,
        features=h.features,
        base=h.base,
        torque_history=h.torque_history,
    )
    inp = None
    if h.features != "liquid":  # skip features: the calibration raster's input counts
        (name,) = graph.inputs
        raster = np.asarray(ctx.calibration[name]["raster"])
        inp = raster[: samples * T].reshape(samples, T, -1).sum(1)[skip:]
    counts = counts[skip:]
    tau_mean, tau_std = np.asarray(h.tau_mean, np.float64), np.asarray(h.tau_std, np.float64)
    taps = int(h.torque_history)  # a torque window: the same spread at every tap
    noise = np.random.default_rng(seed).standard_normal((len(counts), int(h.dof) * taps))
    prev = np.tile(tau_mean, taps) + np.tile(tau_std, taps) * noise
    return spec.inputs(counts, prev, inp)  # the readout's own normalization (nirc.readout)


class Quantize:
    """Compiler pass: attach the integer parameters of DESIGN §3 to every population and connection.

    Sets ``Population.quant`` (du, dv, vth, bias_mant, bias_exp), ``Population.scale``,
    ``Connection.mantissa``/``exp``/``bias_mantissa``; report under ``graph.reports["quantize"]``;
    its warnings also go to the compile context.

    ``readout_quantizer``: a function ``(layers, calib_inputs) -> program`` whose result has
    ``host_program()``; by default :func:`nirc.readout_int8.quantize_readout`. The pass stores
    the int8 readout in ``graph.host.quant_readout``, calibrated on
    :func:`readout_calibration_inputs`.
    """

    name = "quantize"
    requires = frozenset({"calibrated"})
    ensures = frozenset({"quantized"})

    def __init__(
        self,
        headroom: float = 2.0,
        readout_quantizer: Callable[..., Any] | None = None,
        int8_readout: bool = True,
    ):
        from nirc.readout_int8 import quantize_readout

        self.headroom = float(headroom)
        self.readout_quantizer = (readout_quantizer or quantize_readout) if int8_readout else None

    def run(self, graph: Graph, ctx: CompileContext) -> Graph:
        q, report = quantize(graph.populations, graph.connections, ctx.calibration, self.headroom)
        for name, qp in q.populations.items():
            p = graph.populations[name]
            p.quant = qp.params()
            p.scale = qp.scale
        for name, qc in q.connections.items():
            c = graph.connections[name]
            c.mantissa, c.exp, c.bias_mantissa = qc.mantissa, qc.exp, qc.bias_mantissa
        membrane = graph.host is not None and graph.host.window_population in graph.populations
        membrane = membrane and graph.populations[graph.host.window_population].kind == "li"
        if membrane:  # window-end membranes: the host's per-joint affine stays float (7 MACs)
            report["readout_int8"] = {"skipped": "membrane readout of a non-spiking window"}
        elif self.readout_quantizer is not None and graph.host is not None and graph.host.layers:
            z0 = readout_calibration_inputs(graph, ctx)
            if z0 is None:
                report["warnings"].append(
                    "int8 readout: no calibration spikes of the window population; the readout stays float"
                )
            else:
                program = self.readout_quantizer(graph.host.layers, z0)
                graph.host.quant_readout = program.host_program()
                report["readout_int8"] = {
                    k: v for k, v in program.report.items() if isinstance(v, int | float | str)
                }
        graph.reports[self.name] = report
        ctx.warnings.extend(f"quantize: {w}" for w in report["warnings"])
        return graph
