"""The readout's torque history (nirc.readout): the batch rule and the host's memory agree, the
spec lays the window out, and the settings are checked."""

from __future__ import annotations

import numpy as np
import pytest

from nirc.errors import NircError
from nirc.readout import ReadoutSpec, TorqueHistory, torque_window


def test_window_is_the_last_torques_clamped_at_each_episode_start():
    prev = np.arange(10, dtype=np.float64).reshape(5, 2)  # row k holds τ[k−1]
    episode = np.array([0, 0, 0, 1, 1])
    w = torque_window(prev, episode, 3)
    assert w.shape == (5, 6)
    # sample 2: τ[k−1], τ[k−2], τ[k−3] = rows 2, 1, 0; sample 3 starts an episode: every tap is row 3
    np.testing.assert_array_equal(w[2], [4, 5, 2, 3, 0, 1])
    np.testing.assert_array_equal(w[0], [0, 1, 0, 1, 0, 1])
    np.testing.assert_array_equal(w[3], [6, 7, 6, 7, 6, 7])
    np.testing.assert_array_equal(w[4], [8, 9, 6, 7, 6, 7])
    assert torque_window(prev, episode, 1) is not None and np.array_equal(
        torque_window(prev, episode, 1), prev
    )


@pytest.mark.parametrize("history", [1, 2, 4])
def test_the_hosts_memory_builds_the_same_windows_in_any_pieces(history):
    rng = np.random.default_rng(history)
    prev = rng.normal(size=(23, 7))
    episode = np.r_[np.zeros(9, int), np.ones(14, int)]
    want = torque_window(prev, episode, history)
    mem = TorqueHistory(history)
    got = []
    for ep in (0, 1):
        mem.reset()
        rows = np.flatnonzero(episode == ep)
        for a, b in ((0, 1), (1, 4), (4, 5), (5, len(rows))):  # one sample, several, one, the rest
            got.append(mem.window(prev[rows[a:b]]))
    np.testing.assert_array_equal(np.concatenate(got), want)


def _spec(history: int, residual: bool = True) -> ReadoutSpec:
    rng = np.random.default_rng(0)
    dof, n = 3, 4
    w = rng.normal(size=(dof, n + dof * history))
    return ReadoutSpec(
        [(w, rng.normal(size=dof))],
        np.zeros(n),
        np.ones(n),
        np.array([1.0, 2.0, 3.0]),
        np.array([2.0, 2.0, 4.0]),
        "applied",
        residual,
        np.full(dof, 0.5),
        torque_history=history,
    )


def test_spec_normalises_every_tap_and_adds_back_only_the_latest_torque():
    spec = _spec(2)
    counts, window = np.ones((1, 4)), np.array([[3.0, 4.0, 7.0, 5.0, 6.0, 11.0]])
    z0 = spec.inputs(counts, window)
    np.testing.assert_allclose(z0[0, 4:], [1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
    out = spec(counts, window)
    w, b = spec.layers[0]
    np.testing.assert_allclose(out, window[:, :3] + (z0 @ w.T + b) * 0.5)
    offset, scale = spec.input_affine()
    np.testing.assert_allclose((spec.raw_inputs(counts, window) - offset) / scale, z0)
    assert spec.torque_width == 6


def test_bad_torque_history_is_refused():
    with pytest.raises(NircError, match="torque_history = 0: must be an integer from 1 to 32"):
        _spec(0)
    with pytest.raises(NircError, match="needs the previous-torque input"):
        ReadoutSpec(
            [(np.zeros((3, 4)), np.zeros(3))], np.zeros(4), np.ones(4), np.zeros(3), np.ones(3),
            "none", False, torque_history=2,
        )  # fmt: skip
    with pytest.raises(NircError, match="must be an integer from 1 to 32"):
        TorqueHistory(33)


def test_ridge_readout_recovers_a_linear_map_and_its_strength_follows_the_validation_tail():
    from models.readout import RIDGES, fit_ridge

    rng = np.random.default_rng(1)
    w_true = rng.normal(size=(3, 6))
    z = rng.normal(size=(400, 6))
    y = z @ w_true.T + 0.25
    fit = fit_ridge(z[:300], y[:300], z[300:], y[300:])
    ((w, b),) = fit.layers
    assert w.shape == (3, 6) and b.shape == (3,)
    np.testing.assert_allclose(w, w_true, atol=1e-3)
    np.testing.assert_allclose(b, 0.25, atol=1e-3)
    assert fit.ridge == RIDGES[0] and fit.best_epoch == 0 and len(fit.val_loss) == len(RIDGES)
    noise = rng.normal(size=(400, 3))  # nothing to learn: the strongest shrinkage wins
    assert fit_ridge(z[:300], noise[:300], z[300:], noise[300:]).ridge == RIDGES[-1]
