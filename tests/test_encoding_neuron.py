"""The float neuron step (DESIGN §2) and the host encoders: closed-form cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from nirc.encoding import (
    ENCODERS,
    ENCODINGS,
    Encoder,
    delta_counts,
    encode_episodes,
    encoder_from_config,
    episode_slices,
    evenly_spread,
    population_rates,
)
from nirc.errors import NircError
from nirc.neuron import LIFParams, cuba_lif_step


def run_neuron(a_seq, p, xp=np):
    n = len(a_seq[0])
    z = xp.zeros(n, dtype=xp.float64)
    i, v = z, z
    refr = xp.zeros(n, dtype=xp.int64) if p.refractory else None
    out = []
    for a in a_seq:
        i, v, s, refr = cuba_lif_step(i, v, refr, xp.asarray(a, dtype=xp.float64), p)
        out.append((i, v, s))
    return out


def test_current_impulse_response_decays_geometrically():
    p = LIFParams(delta_i=0.25, delta_v=0.5, v_th=1e9)
    out = run_neuron([[1.0]] + [[0.0]] * 5, p)
    assert [float(o[0][0]) for o in out] == pytest.approx([0.75**k for k in range(6)])


def test_voltage_integrates_current_and_bias():
    p = LIFParams(delta_i=1.0, delta_v=0.5, v_th=1e9, bias=0.1)
    out = run_neuron([[1.0], [0.0], [0.0]], p)
    # i = 1, 0, 0 (δ_i = 1); v = 1.1, 0.55 + 0.1, 0.325 + 0.1
    assert [float(o[1][0]) for o in out] == pytest.approx([1.1, 0.65, 0.425])


def test_spike_resets_voltage_not_current():
    p = LIFParams(delta_i=0.5, delta_v=0.0, v_th=1.0)
    out = run_neuron([[1.5], [0.0]], p)
    i0, v0, s0 = out[0]
    assert bool(s0[0]) and float(v0[0]) == 0.0 and float(i0[0]) == 1.5
    assert float(out[1][0][0]) == 0.75  # the current keeps decaying


def test_threshold_is_strict():
    p = LIFParams(delta_i=1.0, delta_v=1.0, v_th=1.0)
    assert not bool(run_neuron([[1.0]], p)[0][2][0])


def test_refractory_holds_voltage_for_r_steps():
    p = LIFParams(delta_i=0.0, delta_v=0.0, v_th=0.5, refractory=2)  # constant current 1 after the first step
    spikes = [bool(o[2][0]) for o in run_neuron([[1.0]] + [[0.0]] * 8, p)]
    assert spikes == [True, False, False, True, False, False, True, False, False]


def test_numpy_and_torch_agree_exactly(rng):
    p = LIFParams(
        delta_i=rng.uniform(0.1, 0.9, 20),
        delta_v=rng.uniform(0.05, 0.5, 20),
        v_th=1.0,
        bias=0.01,
        refractory=1,
    )
    a = rng.normal(0.2, 0.5, (50, 20))
    pt = LIFParams(
        *(
            torch.as_tensor(x) if isinstance(x, np.ndarray) else x
            for x in (p.delta_i, p.delta_v, p.v_th, p.bias)
        ),
        refractory=1,
    )
    ref = run_neuron(a, p)
    tor = run_neuron(torch.as_tensor(a), pt, xp=torch)
    for (i1, v1, s1), (i2, v2, s2) in zip(ref, tor, strict=True):
        assert (
            np.array_equal(s1, s2.numpy())
            and np.array_equal(v1, v2.numpy())
            and np.array_equal(i1, i2.numpy())
        )


@given(st.integers(0, 12), st.integers(1, 12))
def test_evenly_spread_places_exactly_n_spikes(n, steps):
    n = min(n, steps)
    r = evenly_spread(np.array([n]), steps)[:, 0]
    assert r.sum() == n
    assert list(np.flatnonzero(r)) == [int(np.floor(j * steps / n)) for j in range(n)]


def test_population_fields_follow_their_parameters():
    # the receptive fields are memoised per parameter set: a change of lo, hi or width is seen
    enc = Encoder("population", 2, 4, fields=5, lo=[-1.0, 0.0], hi=[1.0, 2.0])
    x = np.array([[0.3, 1.1], [-0.9, 0.2]])
    for lo, hi, width in [
        ([-1.0, 0.0], [1.0, 2.0], 1.0),
        ([-2.0, 0.0], [1.0, 2.0], 1.0),
        ([-1.0, 0.0], [1.0, 2.0], 0.5),
    ]:
        p = {**enc.params, "lo": np.array(lo), "hi": np.array(hi), "width": width}
        k = np.arange(5)
        centres = np.array(lo)[:, None] + ((np.array(hi) - np.array(lo)) / 4)[:, None] * k
        sigma = width * (np.array(hi) - np.array(lo))[:, None] / 4
        expect = np.exp(-0.5 * ((x[..., None] - centres) / sigma) ** 2).reshape(2, 10)
        np.testing.assert_allclose(population_rates(x, p), expect, rtol=1e-12)


def test_delta_counts_follow_paper_equations():
    dx = np.array([[0.35, -0.12, 0.0, 5.0]])
    c = delta_counts(dx, np.full(4, 0.1), steps=10)
    # n = min(floor(|Δx|/θ), T) on the channel of the sign: [d0+, d0-, d1+, d1-, ...]
    assert c.tolist() == [[3, 0, 0, 1, 0, 0, 10, 0]]


def test_delta_encoder_first_sample_is_sent_as_is_and_state_carries():
    enc = Encoder("delta", 2, 5, theta=0.1)
    x = np.array([[0.35, 0.0], [0.56, -0.2], [0.56, -0.2]])
    r = enc.encode(x).reshape(3, 5, 4).sum(1)
    assert r.tolist() == [[3, 0, 0, 0], [2, 0, 0, 2], [0, 0, 0, 0]]
    enc.reset()
    one_by_one = np.vstack([enc.encode(xi) for xi in x])
    enc.reset()
    assert np.array_equal(one_by_one, enc.encode(x))


def test_rate_encoder_is_seeded_and_direct_encoder_injects_values():
    a = Encoder("rate", 3, 8, rate_gain=0.5, seed=4).encode(np.ones((20, 3)))
    b = Encoder("rate", 3, 8, rate_gain=0.5, seed=4).encode(np.ones((20, 3)))
    assert np.array_equal(a, b) and 0.3 < a[:, 0::2].mean() < 0.7 and a[:, 1::2].sum() == 0
    d = Encoder("direct", 2, 3).encode(np.array([[0.5, -2.0]]))
    assert d.tolist() == [[0.5, 0.0, 0.0, 2.0]] * 3


@settings(max_examples=20)
@given(st.sampled_from(["lasso", "", "Delta"]))
def test_unknown_encoding_is_a_user_error(kind):
    with pytest.raises(NircError, match="unknown encoding"):
        Encoder(kind, 2, 5)


def test_bad_theta_is_a_user_error():
    with pytest.raises(NircError, match="θ"):
        Encoder("delta", 2, 5, theta=[0.1, 0.0])


def _registry_params(name: str, dims: int) -> dict:
    p = {"theta": np.linspace(0.05, 0.2, dims)} if name in ("delta", "hybrid") else {}
    if name in ("population", "hybrid"):
        p.update(fields=5, lo=np.full(dims, -2.0), hi=np.linspace(1.0, 2.0, dims))
    return p


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_batched_form_equals_independent_single_streams(name):
    """The registry's batched form (torch backend) gives each stream the single-stream raster."""
    rng = np.random.default_rng(1)
    x = rng.normal(0, 1, (3, 7, 4))  # [B, N, d]
    proto = Encoder(name, 4, 5, **_registry_params(name, 4))
    batch = proto.batch(3)
    got = np.concatenate([batch.encode(x[:, :4]), batch.encode(x[:, 4:])], axis=1)  # state carries
    for b in range(3):
        single = Encoder(name, 4, 5, **_registry_params(name, 4))
        np.testing.assert_array_equal(got[b], single.encode(x[b]))
    batch.reset()
    np.testing.assert_array_equal(batch.encode(x), got)


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_channels_and_spike_bound_hold(name):
    rng = np.random.default_rng(2)
    enc = Encoder(name, 3, 6, **_registry_params(name, 3))
    x = rng.normal(0, 3, (50, 3))
    r = enc.encode(x)
    assert r.shape == (50 * 6, enc.channels) == (300, ENCODERS[name].channels(3, _registry_params(name, 3)))
    per_sample = (r != 0).reshape(50, 6, -1).sum((1, 2))
    assert per_sample.max() <= enc.max_spikes_per_sample()


@pytest.mark.parametrize(
    ("name", "params", "match"),
    [
        ("rate", {"rate_gain": -1.0}, r"rate_gain .*= -1 is outside the allowed range \(0, ∞\)"),
        ("rate", {"seed": 1.5}, "seed .*integer"),
        ("rate", {"theta": 0.1}, "unknown parameter 'theta'"),
        ("direct", {"rate_gain": 0.5}, "unknown parameter 'rate_gain'; valid: none"),
        ("delta", {"theta": [0.1, 0.2, 0.3]}, r"theta has shape \(3,\), expected a scalar or \[2\]"),
        ("population", {"fields": 1}, r"fields .*= 1 is outside the allowed range an integer in \[2, 256\]"),
        ("population", {"gain": 1.5}, r"gain .*= 1.5 is outside the allowed range \(0, 1\]"),
        ("population", {"width": 0}, r"width .*= 0 is outside the allowed range \(0, 16\]"),
        (
            "population",
            {"lo": [0.0, 1.0], "hi": [1.0, 1.0]},
            r"value 1's range \[lo, hi\] = \[1, 1\] is empty",
        ),
        ("population", {"stochastic": 2}, "stochastic .*outside"),
        ("hybrid", {"theta": -1.0}, "theta .*= -1 is outside"),
        ("hybrid", {"rate_gain": 0.5}, "unknown parameter 'rate_gain'"),
    ],
)
def test_bad_encoder_parameters_name_parameter_value_and_range(name, params, match):
    with pytest.raises(NircError, match=match):
        Encoder(name, 2, 5, **params)


def test_population_code_is_gaussian_fields_as_evenly_spread_counts():
    """DESIGN §2: k fields per value, centres spanning [lo, hi], rate gain·exp(−½((x−c)/σ)²) with
    σ = width·spacing, round(r·T) spikes per channel spread evenly over the T steps."""
    T, lo, hi = 10, np.array([-1.0, 0.0]), np.array([1.0, 4.0])
    enc = Encoder("population", 2, T, fields=5, width=0.8, gain=0.9, lo=lo, hi=hi)
    assert enc.channels == 10 and np.all(enc.signs == 1.0)
    x = np.array([[0.0, 4.0], [-3.0, 1.5], [0.25, 2.0]])
    r = enc.encode(x).reshape(3, T, 10)
    centres = [np.linspace(-1, 1, 5), np.linspace(0, 4, 5)]
    for k in range(3):
        for d in range(2):
            sigma = 0.8 * (hi[d] - lo[d]) / 4
            rate = 0.9 * np.exp(-0.5 * ((x[k, d] - centres[d]) / sigma) ** 2)
            want = np.floor(rate * T + 0.5)
            np.testing.assert_array_equal(r[k, :, d * 5 : d * 5 + 5].sum(0), want)
            for j in range(5):  # evenly spread: spikes at floor(i·T/n)
                n = int(want[j])
                if n:
                    assert list(np.flatnonzero(r[k, :, d * 5 + j])) == [i * T // n for i in range(n)]
    # the value itself, not its change: the same x gives the same raster whatever came before
    np.testing.assert_array_equal(enc.encode(x[2:]), r[2].reshape(T, 10))
    assert enc.max_spikes_per_sample() == 2 * 5 * 9


def test_population_bernoulli_is_seeded_and_has_the_rate():
    kw = {"fields": 4, "stochastic": 1, "seed": 3, "lo": [-1.0], "hi": [1.0]}
    x = np.zeros((4000, 1))
    a, b = Encoder("population", 1, 5, **kw).encode(x), Encoder("population", 1, 5, **kw).encode(x)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, Encoder("population", 1, 5, **{**kw, "seed": 4}).encode(x))
    want = np.exp(-0.5 * (np.linspace(-1, 1, 4) / (2 / 3)) ** 2)
    np.testing.assert_allclose(a.mean(0), want, atol=0.02)


def test_hybrid_is_delta_then_population_channels():
    theta, lo, hi = np.array([0.1, 0.2]), np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    x = np.random.default_rng(4).normal(0, 0.5, (9, 2))
    h = Encoder("hybrid", 2, 6, theta=theta, fields=3, lo=lo, hi=hi)
    d = Encoder("delta", 2, 6, theta=theta)
    p = Encoder("population", 2, 6, fields=3, lo=lo, hi=hi)
    np.testing.assert_array_equal(h.encode(x), np.concatenate([d.encode(x), p.encode(x)], axis=1))
    assert h.channels == 4 + 6 and list(h.signs) == [1, -1, 1, -1] + [1] * 6
    assert h.max_spikes_per_sample() == d.max_spikes_per_sample() + p.max_spikes_per_sample()


def test_training_range_spans_the_training_rows():
    from nirc.encoding import training_range

    x = np.c_[np.linspace(-2, 3, 101), np.full(101, 0.5)]
    lo, hi = training_range(x)
    np.testing.assert_allclose(lo, [-2, -0.5]) and np.testing.assert_allclose(hi, [3, 1.5])
    lo, hi = training_range(x, 0.1)
    np.testing.assert_allclose([lo[0], hi[0]], [-1.5, 2.5])
    with pytest.raises(NircError, match="quantile"):
        training_range(x, 0.5)


def test_encoder_from_config_reads_model_and_host_configs():
    theta = np.full(2, 0.1)
    a = encoder_from_config({"encoding": "rate", "steps": 4, "rate_gain": 0.3, "seed": 9}, 2, theta)
    b = encoder_from_config(
        {"encoding": "rate", "steps_per_sample": 4, "rate_gain": 0.3, "encoder_seed": 9}, 2
    )
    assert a.params == b.params == {"rate_gain": 0.3, "seed": 9}
    d = encoder_from_config({"encoding": "delta", "steps": 4}, 2, theta)
    assert np.array_equal(d.theta, theta) and d.input_kind == "spikes"
    assert encoder_from_config({"encoding": "direct", "steps": 4}, 2, theta).input_kind == "current"
    assert ENCODINGS == tuple(ENCODERS) == ("delta", "direct", "rate", "population", "hybrid")


def test_episode_slices_restart_the_encoder():
    x = np.array([[0.35, 0.0], [0.56, -0.2], [0.9, 0.1]])
    enc = Encoder("delta", 2, 5, theta=0.1)
    rasters = {s: r for s, _, r in encode_episodes(enc, x, np.array([0, 0, 1]))}
    fresh = Encoder("delta", 2, 5, theta=0.1)
    np.testing.assert_array_equal(rasters[2], fresh.encode(x[2:]))  # sent as it is after the restart
    assert list(episode_slices(np.array([4, 4, 1, 1, 1, 4]))) == [(0, 2), (2, 5), (5, 6)]


@given(st.integers(1, 12), st.integers(0, 3))
def test_spread_rows_is_evenly_spread_sample_major(steps, seed):
    """The table lookup of the encoders equals evenly_spread laid out as the chip's rows."""
    from nirc.encoding import spread_rows

    n = np.random.default_rng(seed).integers(0, steps + 1, (2, 3, 5))
    want = np.moveaxis(evenly_spread(n, steps), 0, -2).reshape(2, 3 * steps, 5)
    np.testing.assert_array_equal(spread_rows(n, steps), want)
