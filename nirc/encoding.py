"""The encoder registry of DESIGN §2 (host side): normalized samples → input raster.

Every encoder is one :class:`EncoderSpec` in :data:`ENCODERS`: its name, its parameters (with
their allowed ranges, checked once in :meth:`EncoderSpec.check`), its channel count, its
spike-count bound per sample, and its forward written once over samples with leading stream
dimensions ``[..., N, d] → [..., N·T, channels]``: the single-stream host encoder
(:class:`Encoder`) and the batched executors (:class:`BatchEncoder`, used by the torch
backend) run the same function. Adding an encoder is adding one record here.

Channel layouts. The paper's encoders (delta, direct, rate) have two channels per input
dimension, interleaved ``[d0+, d0−, d1+, d1−, ...]``; the population code has ``fields`` channels
per dimension ``[d0f0 … d0f(k−1), d1f0, …]``; the hybrid is the delta channels followed by the
population channels. :meth:`EncoderSpec.signs` says which channels carry a negative quantity (the
liquid's inhibitory input synapses, paper Fig. 2a). Every encoder emits ``T`` raster rows per
control sample. They are stateful only through what the design says carries over (delta: the
previous sample; rate and Bernoulli population: the seeded generator), so feeding a sequence in
one call or sample by sample gives the same raster.

Encoders of absolute state (DESIGN §2, "population encoding"): delta spikes carry only changes
of x, never x itself, so a readout cannot learn gravity or inertia (they depend on q). The
population code gives each of the 3·dof normalized values ``fields`` Gaussian receptive fields
whose centres span the value's training range ``[lo, hi]`` (:func:`training_range`, recorded in
the model and the artifact's host program); channel j of value x fires at the rate
``r_j = gain·exp(−½((x − c_j)/σ)²)``, ``c_j = lo + j·(hi − lo)/(k − 1)``,
``σ = width·(hi − lo)/(k − 1)``, as ``round(r_j·T)`` spikes spread evenly over the T steps
(deterministic, :func:`evenly_spread`), or, with ``stochastic = 1``, as seeded Bernoulli spikes
of probability r_j per step. The per-episode restart (encoder
reset at every episode start) is :func:`episode_slices`, used by every caller that encodes a
dataset.
"""

from __future__ import annotations

import copy
import functools
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from nirc.errors import NircError


def evenly_spread(n: np.ndarray, steps: int) -> np.ndarray:
    """0/1 raster [steps, *n.shape]: ``n`` spikes (0 ≤ n ≤ steps) at steps ``floor(j·steps/n)``, j < n."""
    t = np.arange(steps).reshape((steps,) + (1,) * n.ndim)
    # spike at t iff some j < n has floor(j*steps/n) == t  ⇔  ceil(t*n/steps) < ceil((t+1)*n/steps)
    nn = n[None].astype(np.int64)
    first_j_at_or_after = -((-t * nn) // steps)
    first_j_after = -((-(t + 1) * nn) // steps)
    return (first_j_after > first_j_at_or_after).astype(np.uint8)


@functools.lru_cache(maxsize=16)
def _spread_table(steps: int) -> np.ndarray:
    """[steps + 1, steps]: row n is :func:`evenly_spread` of n spikes (read-only)."""
    table = np.ascontiguousarray(evenly_spread(np.arange(steps + 1), steps).T)
    table.flags.writeable = False
    return table


def spread_rows(n: np.ndarray, steps: int) -> np.ndarray:
    """Counts ``n`` [..., N, c] (0 ≤ n ≤ steps) → the raster rows uint8 [..., N·T, c]
    (sample-major, as the chip sees the steps) of :func:`evenly_spread`, by table lookup: the
    closed loop encodes one sample per call, where numpy's per-operation cost dominates."""
    r = _spread_table(int(steps))[n]  # [..., N, c, T]
    r = np.swapaxes(r, -1, -2)  # [..., N, T, c]
    return r.reshape(r.shape[:-3] + (r.shape[-3] * steps, r.shape[-1]))


def delta_counts(dx: np.ndarray, theta: np.ndarray, steps: int) -> np.ndarray:
    """Spikes per channel for changes ``dx`` [..., d]: ``n = min(floor(|Δx|/θ), T)`` on the sign's channel."""
    n = np.minimum(np.floor(np.abs(dx) / theta), steps).astype(np.int64)
    out = np.zeros(dx.shape[:-1] + (2 * dx.shape[-1],), dtype=np.int64)
    out[..., 0::2] = np.where(dx > 0, n, 0)
    out[..., 1::2] = np.where(dx < 0, n, 0)
    return out


def round_half_up(a: np.ndarray) -> np.ndarray:
    """round(a) with halves rounded up (numpy's ``round`` rounds halves to even)."""
    return np.floor(np.asarray(a, dtype=np.float64) + 0.5)


# ---------------------------------------------------------------- parameters
@dataclass(frozen=True)
class Param:
    """One encoder parameter: default, allowed range (``lo``/``hi`` inclusive unless ``open_lo``),
    per input dimension or scalar, and what it means (for error messages and ``--help``)."""

    name: str
    default: float
    lo: float
    hi: float = np.inf
    open_lo: bool = False
    per_dim: bool = False
    integer: bool = False
    doc: str = ""

    def range_text(self) -> str:
        hi = "∞)" if self.hi == np.inf else f"{self.hi:g}]"
        lo = "(−∞" if self.lo == -np.inf else f"{'(' if self.open_lo else '['}{self.lo:g}"
        return f"{lo}, {hi}"

    def check(self, encoder: str, value: Any, dims: int) -> Any:
        a = np.asarray(value, dtype=np.float64)
        if self.per_dim:
            try:
                a = np.broadcast_to(a, (dims,)).copy()
            except ValueError:
                raise NircError(
                    f"{encoder} encoder: parameter {self.name} has shape {np.shape(value)}, "
                    f"expected a scalar or [{dims}]"
                ) from None
        elif a.ndim != 0:
            raise NircError(f"{encoder} encoder: parameter {self.name} must be a scalar, got shape {a.shape}")
        low_ok = a > self.lo if self.open_lo else a >= self.lo
        ok = np.isfinite(a) & low_ok & (a <= self.hi)
        if self.integer:
            ok &= a == np.round(a)
        if not np.all(ok):
            bad = a[~ok].flat[0] if a.ndim else float(a)
            kind = "an integer in " if self.integer else ""
            raise NircError(
                f"{encoder} encoder: parameter {self.name}{f' ({self.doc})' if self.doc else ''} = {bad:g} "
                f"is outside the allowed range "
                f"{kind}{self.range_text()}"
            )
        if self.per_dim:
            return a
        return int(a) if self.integer else float(a)


# ---------------------------------------------------------------- the forms, written once
# state: whatever the encoder carries from one call to the next (None after a reset)
EncodeFn = Callable[[np.ndarray, dict, int, Any], tuple[np.ndarray, Any]]


def _delta(x: np.ndarray, p: dict, steps: int, prev: np.ndarray | None) -> tuple[np.ndarray, Any]:
    """Paper eqs. e–g: Δx_k = x_k − x_{k−1} (the first sample after a reset is sent as it is)."""
    first = x[..., :1, :] if prev is None else prev[..., None, :]
    dx = x - np.concatenate([first, x[..., :-1, :]], axis=-2)
    if prev is None:
        dx[..., 0, :] = x[..., 0, :]
    return spread_rows(delta_counts(dx, p["theta"], steps), steps), x[..., -1, :].copy()


def _direct(x: np.ndarray, p: dict, steps: int, state: Any) -> tuple[np.ndarray, Any]:
    """The normalized value as input current, split by sign, held for the T steps."""
    cur = np.empty(x.shape[:-1] + (2 * x.shape[-1],))
    cur[..., 0::2], cur[..., 1::2] = np.maximum(x, 0), np.maximum(-x, 0)
    return np.repeat(cur, steps, axis=-2), None


def _rate(x: np.ndarray, p: dict, steps: int, rngs: list | None) -> tuple[np.ndarray, Any]:
    """Seeded Bernoulli spikes with probability min(|x|·gain, 1) on the sign's channel; one
    generator per stream, each seeded like a fresh single-stream encoder."""
    lead = x.shape[:-2]
    streams = int(np.prod(lead)) if lead else 1
    if rngs is None:
        rngs = [np.random.default_rng(int(p["seed"])) for _ in range(streams)]
    xs = x.reshape((streams,) + x.shape[-2:])
    out = []
    for xb, rng in zip(xs, rngs, strict=True):
        n, d = xb.shape
        prob = np.clip(np.abs(xb) * p["rate_gain"], 0.0, 1.0)
        fire = rng.random((n, steps, d)) < prob[:, None, :]
        r = np.zeros((n, steps, 2 * d), dtype=np.uint8)
        r[..., 0::2] = fire & (xb[:, None, :] > 0)
        r[..., 1::2] = fire & (xb[:, None, :] < 0)
        out.append(r.reshape(n * steps, 2 * d))
    return np.stack(out).reshape(lead + out[0].shape), rngs


def _streams(x: np.ndarray) -> tuple[tuple[int, ...], int]:
    lead = x.shape[:-2]
    return lead, (int(np.prod(lead)) if lead else 1)


def population_rates(x: np.ndarray, p: Mapping[str, Any]) -> np.ndarray:
    """Receptive-field rates r ∈ [0, gain] of values x [..., d] → [..., d·fields] (module docstring)."""
    centres, sigma = receptive_fields(p)
    r = float(p["gain"]) * np.exp(-0.5 * ((x[..., None] - centres) / sigma) ** 2)
    return r.reshape(x.shape[:-1] + (x.shape[-1] * centres.shape[1],))


_FIELDS: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def receptive_fields(p: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """Centres [d, k] and widths σ [d, 1] of the population code (module docstring), computed once
    per parameter set (the closed loop encodes every control step; read-only arrays)."""
    k = int(p["fields"])
    lo, hi = np.asarray(p["lo"], np.float64), np.asarray(p["hi"], np.float64)
    key = (k, float(p["width"]), lo.shape, lo.tobytes(), hi.tobytes())
    got = _FIELDS.get(key)
    if got is None:
        spacing = (hi - lo) / (k - 1)
        centres = lo[:, None] + spacing[:, None] * np.arange(k)[None, :]  # [d, k]
        sigma = (float(p["width"]) * spacing)[:, None]
        for a in (centres, sigma):
            a.flags.writeable = False
        if len(_FIELDS) >= 64:  # many parameter sets (a search): keep the memo small
            _FIELDS.clear()
        got = _FIELDS[key] = (centres, sigma)
    return got


def _population(x: np.ndarray, p: dict, steps: int, rngs: list | None) -> tuple[np.ndarray, Any]:
    """Gaussian receptive fields (module docstring): round(r·T) evenly spread spikes, or seeded
    Bernoulli spikes (one generator per stream, each seeded like a fresh single-stream encoder)."""
    r = population_rates(x, p)  # [..., N, c]
    if not int(p["stochastic"]):
        n = np.minimum(round_half_up(r * steps), steps).astype(np.int64)
        return spread_rows(n, steps), None
    lead, streams = _streams(x)
    if rngs is None:
        rngs = [np.random.default_rng(int(p["seed"])) for _ in range(streams)]
    rs = r.reshape((streams,) + r.shape[-2:])
    out = [
        (rng.random((rb.shape[0], steps, rb.shape[1])) < rb[:, None, :])
        .astype(np.uint8)
        .reshape(rb.shape[0] * steps, rb.shape[1])
        for rb, rng in zip(rs, rngs, strict=True)
    ]
    return np.stack(out).reshape(lead + out[0].shape), rngs


def _hybrid(x: np.ndarray, p: dict, steps: int, state: Any) -> tuple[np.ndarray, Any]:
    """The delta channels, then the population channels (each with its own carried state)."""
    d_state, p_state = (None, None) if state is None else state
    a, d_state = _delta(x, p, steps, d_state)
    b, p_state = _population(x, p, steps, p_state)
    return np.concatenate([a, b], axis=-1), (d_state, p_state)


def training_range(x_train: np.ndarray, quantile: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) per value of the training rows ``x_train`` [N, d] (normalized units): the
    ``quantile`` and ``1 − quantile`` quantiles (0: min and max); a constant value gets ±1."""
    if not 0 <= quantile < 0.5:
        raise NircError(f"population range quantile must be in [0, 0.5), got {quantile}")
    x = np.asarray(x_train, np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise NircError(f"population range needs training rows [N ≥ 1, d], got shape {x.shape}")
    lo, hi = np.quantile(x, quantile, axis=0), np.quantile(x, 1 - quantile, axis=0)
    flat = hi - lo < 1e-9
    return np.where(flat, lo - 1.0, lo), np.where(flat, hi + 1.0, hi)


def _signed_pairs(dims: int, p: Mapping[str, Any]) -> np.ndarray:
    """+1, −1, +1, −1, …: the '+' and '−' channel of each value."""
    s = np.ones(2 * dims)
    s[1::2] = -1.0
    return s


def _check_range(name: str, p: Mapping[str, Any]) -> None:
    lo, hi = np.asarray(p["lo"]), np.asarray(p["hi"])
    bad = np.flatnonzero(~(hi > lo))
    if bad.size:
        j = int(bad[0])
        raise NircError(
            f"{name} encoder: value {j}'s range [lo, hi] = [{lo[j]:g}, {hi[j]:g}] is empty; need hi > lo"
        )


@dataclass(frozen=True)
class EncoderSpec:
    """One encoder of the registry (see the module docstring)."""

    name: str
    params: tuple[Param, ...]
    forward: EncodeFn
    kind: str  # what the chip's input receives: "spikes" (0/1) or "current" (float)
    doc: str
    channels_per_dim: Callable[[Mapping[str, Any]], int] = field(default=lambda p: 2)
    spike_bound: Callable[[int, int, dict], int] = field(default=lambda dims, steps, p: 2 * dims * steps)
    sign_fn: Callable[[int, Mapping[str, Any]], np.ndarray] = field(default=_signed_pairs)
    cross_check: Callable[[str, Mapping[str, Any]], None] | None = None

    def channels(self, dims: int, params: Mapping[str, Any] | None = None) -> int:
        """Input channels for ``dims`` values (the population code's depend on ``fields``)."""
        return self.channels_per_dim(self.check(dims, params)) * int(dims)

    def signs(self, dims: int, params: Mapping[str, Any] | None = None) -> np.ndarray:
        """+1 per channel carrying a positive quantity, −1 per channel carrying a negative one."""
        return np.asarray(self.sign_fn(int(dims), self.check(dims, params)), dtype=np.float64)

    def max_spikes_per_sample(self, dims: int, steps: int, params: Mapping[str, Any]) -> int:
        """Upper bound of input spikes (or nonzero current entries) one sample can produce."""
        return int(self.spike_bound(int(dims), int(steps), dict(params)))

    def check(self, dims: int, params: Mapping[str, Any] | None = None) -> dict:
        """Validated parameters (defaults filled in); an unknown or out-of-range one is a NircError."""
        params = dict(params or {})
        known = {q.name for q in self.params}
        extra = sorted(set(params) - known)
        if extra:
            raise NircError(
                f"{self.name} encoder: unknown parameter {extra[0]!r}; "
                f"valid: {', '.join(sorted(known)) or 'none'}"
            )
        out = {q.name: q.check(self.name, params.get(q.name, q.default), dims) for q in self.params}
        if self.cross_check is not None:
            self.cross_check(self.name, out)
        return out


DELTA_THETA = Param(
    "theta", 0.1, 0.0, open_lo=True, per_dim=True, doc="change per spike θ (normalized units)"
)
POPULATION_PARAMS = (
    Param("fields", 8, 2, 256, integer=True, doc="receptive fields per value"),
    Param("width", 1.0, 0.0, 16.0, open_lo=True, doc="field σ in units of the centre spacing"),
    Param("gain", 1.0, 0.0, 1.0, open_lo=True, doc="peak rate (spikes per step)"),
    Param("lo", -3.0, -np.inf, per_dim=True, doc="lowest centre (normalized units)"),
    Param("hi", 3.0, -np.inf, per_dim=True, doc="highest centre (normalized units)"),
    Param("stochastic", 0, 0, 1, integer=True, doc="1: seeded Bernoulli spikes instead of evenly spread"),
    Param("seed", 0, 0, 2**63 - 1, integer=True, doc="generator seed (stochastic spikes)"),
)


def _population_bound(dims: int, steps: int, p: Mapping[str, Any]) -> int:
    """Spikes per sample: each channel at most round(gain·T) (T when stochastic)."""
    per = steps if int(p["stochastic"]) else min(steps, int(round_half_up(float(p["gain"]) * steps)))
    return dims * int(p["fields"]) * per


# delta: each dimension fires on one channel only, at most T spikes
ENCODERS: dict[str, EncoderSpec] = {
    "delta": EncoderSpec(
        "delta",
        (DELTA_THETA,),
        _delta,
        "spikes",
        "spikes for the change of each value since the previous sample (paper eqs. e–g)",
        spike_bound=lambda dims, steps, p: dims * steps,
    ),
    "direct": EncoderSpec(
        "direct",
        (),
        _direct,
        "current",
        "the normalized value injected as input current (paper Table II)",
        spike_bound=lambda dims, steps, p: dims * steps,  # nonzero current entries: one sign per value
    ),
    "rate": EncoderSpec(
        "rate",
        (
            Param("rate_gain", 0.5, 0.0, open_lo=True, doc="spike probability per unit |x|"),
            Param("seed", 0, 0, 2**63 - 1, integer=True, doc="generator seed"),
        ),
        _rate,
        "spikes",
        "seeded Bernoulli spikes with probability ∝ |value| (paper Table II)",
        spike_bound=lambda dims, steps, p: dims * steps,
    ),
    "population": EncoderSpec(
        "population",
        POPULATION_PARAMS,
        _population,
        "spikes",
        "Gaussian receptive fields over each value's training range: the absolute state",
        channels_per_dim=lambda p: int(p["fields"]),
        spike_bound=lambda dims, steps, p: _population_bound(dims, steps, p),
        sign_fn=lambda dims, p: np.ones(dims * int(p["fields"])),
        cross_check=_check_range,
    ),
    "hybrid": EncoderSpec(
        "hybrid",
        (DELTA_THETA, *POPULATION_PARAMS),
        _hybrid,
        "spikes",
        "delta channels (changes) followed by population channels (the absolute state)",
        channels_per_dim=lambda p: 2 + int(p["fields"]),
        spike_bound=lambda dims, steps, p: dims * steps + _population_bound(dims, steps, p),
        sign_fn=lambda dims, p: np.concatenate([_signed_pairs(dims, p), np.ones(dims * int(p["fields"]))]),
        cross_check=_check_range,
    ),
}
ENCODINGS = tuple(ENCODERS)  # the names, for choices lists


def encoder_spec(name: str) -> EncoderSpec:
    if name not in ENCODERS:
        raise NircError(f"unknown encoding {name!r}; valid: {', '.join(ENCODERS)}")
    return ENCODERS[name]


# ---------------------------------------------------------------- stateful encoders
class Encoder:
    """Stateful single-stream host encoder. ``encode(x)`` maps normalized samples [N, d] to a raster
    [N·T, channels]; ``reset()`` forgets what carries over (an episode start)."""

    def __init__(self, kind: str, dims: int, steps: int, **params: Any):
        self.spec = encoder_spec(kind)
        if int(steps) != steps or steps < 1:
            raise NircError(f"steps per sample must be an integer ≥ 1, got {steps}")
        if int(dims) != dims or dims < 1:
            raise NircError(f"encoder input dimensions must be an integer ≥ 1, got {dims}")
        self.kind, self.dims, self.steps = kind, int(dims), int(steps)
        self.params = self.spec.check(self.dims, params)
        self.reset()

    @property
    def channels(self) -> int:
        return self.spec.channels(self.dims, self.params)

    @property
    def signs(self) -> np.ndarray:
        """Channel signs (:meth:`EncoderSpec.signs`): the liquid's input synapse signs."""
        return self.spec.signs(self.dims, self.params)

    @property
    def input_kind(self) -> str:
        return self.spec.kind

    @property
    def theta(self) -> np.ndarray | None:
        return self.params.get("theta")

    def max_spikes_per_sample(self) -> int:
        return self.spec.max_spikes_per_sample(self.dims, self.steps, self.params)

    def reset(self) -> None:
        self._state: Any = None

    def _check(self, x: np.ndarray) -> np.ndarray:
        if x.shape[-1] != self.dims:
            raise NircError(f"encoder expects {self.dims} input dimensions, got {x.shape[-1]}")
        return x

    def encode(self, x: np.ndarray) -> np.ndarray:
        x = self._check(np.atleast_2d(np.asarray(x, dtype=np.float64)))
        raster, self._state = self.spec.forward(x, self.params, self.steps, self._state)
        return raster

    def batch(self, streams: int) -> BatchEncoder:
        """``streams`` independent copies of this encoder (fresh state), encoded together."""
        return BatchEncoder(self, streams)


class BatchEncoder(Encoder):
    """B independent host encoders, each exactly the one a single-stream executor would use:
    ``encode`` maps [B, N, d] → [B, N·T, channels] with the registry's forward."""

    def __init__(self, proto: Encoder, streams: int):
        self.__dict__.update(copy.deepcopy({k: v for k, v in proto.__dict__.items() if k != "_state"}))
        self.batch_size = int(streams)
        self.reset()

    def encode(self, x: np.ndarray) -> np.ndarray:
        x = self._check(np.asarray(x, dtype=np.float64))
        if x.ndim != 3 or x.shape[0] != self.batch_size:
            raise NircError(f"batched encoder expects [{self.batch_size}, N, {self.dims}], got {x.shape}")
        raster, self._state = self.spec.forward(x, self.params, self.steps, self._state)
        return raster


# ---------------------------------------------------------------- construction and episodes
def encoder_params(config: Mapping[str, Any], stored: Any = None) -> dict:
    """The registry parameters of ``config``'s encoder.

    ``stored`` is where a model or artifact keeps them: the model's ``encoder`` section or the
    host program's encoder parameters (a mapping name → value), or, as older files did, just the
    delta thresholds θ (an array). Parameters the stored part lacks come from the older config
    keys (``rate_gain``; ``seed`` of a model config, ``encoder_seed`` of a host program)."""
    spec = encoder_spec(str(config["encoding"]))
    if stored is not None and not isinstance(stored, Mapping):
        stored = {"theta": stored}
    stored = dict(stored or {})
    legacy = {
        "rate_gain": config.get("rate_gain"),
        "seed": config.get("encoder_seed", config.get("seed")),
    }
    out = {}
    for q in spec.params:
        v = stored.get(q.name, legacy.get(q.name))
        if v is not None:
            out[q.name] = np.asarray(v).item() if np.ndim(v) == 0 else np.asarray(v, np.float64)
    return out


def encoder_from_config(config: Mapping[str, Any], dims: int, stored: Any = None) -> Encoder:
    """The host encoder a model config or host program describes (see :func:`encoder_params`)."""
    steps = config.get("steps", config.get("steps_per_sample"))
    if steps is None:
        raise NircError("encoder config lacks the steps per sample")
    return Encoder(str(config["encoding"]), dims, int(steps), **encoder_params(config, stored))


def episode_slices(episode: np.ndarray) -> Iterator[tuple[int, int]]:
    """``(start, end)`` of each episode of consecutive equal ids: where encoder and network restart."""
    episode = np.asarray(episode)
    if len(episode) == 0:
        return iter(())
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], len(episode)]
    return zip(starts.tolist(), ends.tolist(), strict=True)


def encode_episodes(
    encoder: Encoder, x: np.ndarray, episode: np.ndarray
) -> Iterator[tuple[int, int, np.ndarray]]:
    """``(start, end, raster)`` per episode, the encoder reset at each start."""
    for s, e in episode_slices(episode):
        encoder.reset()
        yield s, e, encoder.encode(x[s:e])
