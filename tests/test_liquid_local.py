"""The local liquid builder (models/liquid.py, large liquids): the exact builder's distribution in
O(n·fan-in), and the switch that leaves every liquid up to the threshold unchanged."""

from __future__ import annotations

import numpy as np
import pytest

import models.liquid as liquid_mod
from models.liquid import LiquidConfig, build_liquid, grid_positions
from nirc.sparse import issparse, nonzero_entries


def _inhibitory(cfg: LiquidConfig, seed: int) -> np.ndarray:
    n = int(cfg.neurons)
    inhib = np.zeros(n, dtype=bool)
    rng = np.random.default_rng(seed)
    inhib[rng.choice(n, size=int(round(cfg.inhibitory_fraction * n)), replace=False)] = True
    return inhib


def _probabilities(cfg: LiquidConfig, inhib: np.ndarray, radius: float = np.inf) -> np.ndarray:
    """The paper's connection probability of every [post, pre] pair (dense; small n only)."""
    pos = grid_positions(len(inhib))
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    c_tab = np.array([[cfg.c_ee, cfg.c_ei], [cfg.c_ie, cfg.c_ii]])
    t = inhib.astype(int)
    p = np.minimum(1.0, c_tab[t[None, :], t[:, None]] * np.exp(-d / cfg.lam))
    return np.where(d <= radius, p, 0.0)


def _statistics(w, inhib: np.ndarray, bins: np.ndarray) -> dict[str, np.ndarray]:
    post, pre, val = nonzero_entries(w)
    pos = grid_positions(len(inhib))
    d = np.linalg.norm(pos[post] - pos[pre], axis=1)
    kinds = [np.sum((inhib[pre] == a) & (inhib[post] == b)) for a in (False, True) for b in (False, True)]
    return {
        "synapses": np.array(len(post)),
        "kinds": np.array(kinds),  # ee, ei, ie, ii (pre→post)
        "distance": np.histogram(d, bins=bins)[0],
        "negative": np.array(np.sum(val < 0)),
        "magnitude": np.array(np.abs(val).mean()),
        "negative_is_inhibitory_pre": np.array(np.all((val < 0) == inhib[pre])),
    }


@pytest.mark.parametrize("n, lam", [(1500, 2.0), (2000, 0.7)])
def test_local_builder_matches_the_exact_builders_statistics(n, lam):
    """Mean fan-in, synapse kinds (E/I), the distance profile and the weights: the local builder's
    liquid and the exact builder's agree with each other and with the expected counts of the
    paper's probabilities, within sampling noise. At λ = 0.7 the partner radius is below the grid's
    diagonal, so the truncation is exercised too."""
    cfg = LiquidConfig(neurons=n, lam=lam, seed=5)
    inhib = _inhibitory(cfg, 5)
    exact, _ = liquid_mod._exact_recurrent(cfg, grid_positions(n), inhib, np.random.default_rng(11))
    local = liquid_mod._local_recurrent(cfg, inhib, np.random.default_rng(11))
    assert issparse(local) and local.shape == (n, n)
    radius = liquid_mod.local_radius(cfg, liquid_mod.grid_dims(n))
    if lam < 1:
        assert radius < np.sqrt(sum((d - 1) ** 2 for d in liquid_mod.grid_dims(n)))
    p = _probabilities(cfg, inhib)
    bins = np.array([0, 1.5, 3, 5, 8, 12, 1e9])
    pos = grid_positions(n)
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    expected_hist = np.array([p[(d >= a) & (d < b)].sum() for a, b in zip(bins[:-1], bins[1:], strict=True)])
    t = inhib
    expected_kinds = np.array(
        [p[np.ix_(t == b, t == a)].sum() for a in (False, True) for b in (False, True)]
    )  # rows post, cols pre
    for name, w in (("exact", exact), ("local", local)):
        s = _statistics(w, inhib, bins)
        total = p.sum()
        # Poisson-binomial counts: 5σ ≤ 5·sqrt(expected)
        assert abs(s["synapses"] - total) < 5 * np.sqrt(total), name
        np.testing.assert_array_less(np.abs(s["kinds"] - expected_kinds), 5 * np.sqrt(expected_kinds) + 5)
        np.testing.assert_array_less(np.abs(s["distance"] - expected_hist), 5 * np.sqrt(expected_hist) + 5)
        assert bool(s["negative_is_inhibitory_pre"]), name
        assert abs(float(s["magnitude"]) - float(_statistics(exact, inhib, bins)["magnitude"])) < 0.01
    # the two builders' fan-in per neuron follows the same boundary profile (fewer partners at the faces)
    fan_exact = np.count_nonzero(exact, axis=1)
    fan_local = np.diff(local.tocsr().indptr)
    corner = np.all((pos == 0) | (pos == pos.max(0)), axis=1)
    assert fan_local[corner].mean() < 0.6 * fan_local.mean()
    assert abs(fan_local.mean() - fan_exact.mean()) < 5 * np.sqrt(p.sum()) / n


def test_local_builder_truncates_beyond_its_radius_and_drops_only_a_small_tail():
    cfg = LiquidConfig(neurons=2000, lam=0.7, seed=2)
    inhib = _inhibitory(cfg, 2)
    radius = liquid_mod.local_radius(cfg, liquid_mod.grid_dims(cfg.neurons))
    w = liquid_mod._local_recurrent(cfg, inhib, np.random.default_rng(3))
    post, pre, _ = nonzero_entries(w)
    pos = grid_positions(cfg.neurons)
    assert np.linalg.norm(pos[post] - pos[pre], axis=1).max() <= radius
    full, kept = _probabilities(cfg, inhib), _probabilities(cfg, inhib, radius)
    assert (full.sum() - kept.sum()) / cfg.neurons <= liquid_mod.LOCAL_TAIL_SYNAPSES


def test_build_liquid_switches_builder_above_the_threshold(monkeypatch):
    cfg = LiquidConfig(neurons=600, seed=4)
    small = build_liquid(cfg, 12)
    assert isinstance(small.w_rec, np.ndarray)  # the exact builder, dense at this size
    monkeypatch.setattr(liquid_mod, "LOCAL_BUILDER_ABOVE_NEURONS", 500)
    a, b = build_liquid(cfg, 12), build_liquid(cfg, 12)
    assert issparse(a.w_rec) and a.w_rec.shape == (600, 600)
    for k in ("w_in", "inhibitory", "positions"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    np.testing.assert_array_equal(a.w_rec.toarray(), b.w_rec.toarray())  # same seed → same liquid
    np.testing.assert_array_equal(a.inhibitory, small.inhibitory)  # the E/I choice comes first
    assert not np.any(a.w_in[a.inhibitory])  # input only to excitatory neurons
    c = build_liquid(LiquidConfig(neurons=600, seed=5), 12)
    assert (a.w_rec != c.w_rec).nnz > 0


def test_liquids_up_to_the_threshold_keep_their_synapses():
    """Liquids of the exact builder are unchanged: the shipped model's weights rebuild from its
    config, bit for bit."""
    from pathlib import Path

    from models.lsm import encoder_from_config
    from nirc.modelfile import load_model

    path = Path(liquid_mod.__file__).parent / "pretrained" / "icub.pt"
    m = load_model(path)
    cfg = LiquidConfig.from_dict(m["config"]["liquid"])
    assert cfg.neurons <= liquid_mod.LOCAL_BUILDER_ABOVE_NEURONS
    channels = m["state"]["liquid.w_in"].shape[1]
    enc = encoder_from_config(m["config"], len(m["encoder"]["theta"]), m["encoder"])
    liq = build_liquid(cfg, channels, enc.signs)
    from nirc.sparse import issparse

    def dense(w):  # the model file keeps a sparse liquid sparse
        return w.toarray() if issparse(w) else np.asarray(w)

    np.testing.assert_array_equal(dense(liq.w_rec), dense(m["state"]["liquid.w_rec"]))
    np.testing.assert_array_equal(liq.w_in, m["state"]["liquid.w_in"])


def test_bernoulli_process_is_bernoulli():
    rng = np.random.default_rng(0)
    hits = np.concatenate(list(liquid_mod._bernoulli_process(rng, 0.3, 200_000)))
    assert np.all(np.diff(hits) > 0) and hits.min() >= 0 and hits.max() < 200_000
    assert abs(len(hits) - 60_000) < 5 * np.sqrt(200_000 * 0.3 * 0.7)
    every = np.concatenate(list(liquid_mod._bernoulli_process(rng, 1.0, 1000)))
    np.testing.assert_array_equal(every, np.arange(1000))


def test_large_liquids_partition_into_compact_blocks_along_their_grid():
    """Z-order keeps near neurons together: cut into cores, a local liquid's neurons reach fewer
    cores per spike than cut in index order (slabs), and the frontend hands the grid over."""
    from nirc.frontend import liquid_graph
    from nirc.passes.chip import chip_profile
    from nirc.passes.partition import max_output_axons, morton_order, split_until_fits

    cfg = LiquidConfig(neurons=3000, seed=1)
    inhib = _inhibitory(cfg, 1)
    w = liquid_mod._local_recurrent(cfg, inhib, np.random.default_rng(1))
    pos = grid_positions(cfg.neurons)
    order = morton_order(pos)
    assert sorted(order.tolist()) == list(range(cfg.neurons))
    chip = chip_profile(max_neurons_per_core=128)
    worst = {}
    for name, idx in (("index", np.arange(cfg.neurons)), ("z", order)):
        parts = split_until_fits(idx, abs(w), np.ones(cfg.neurons), [w], chip, use_kl=False)
        core = np.empty(cfg.neurons, np.int64)
        for k, part in enumerate(parts):
            core[part] = k
        worst[name] = max_output_axons(core, [w])
        post, pre, _ = nonzero_entries(w)
        worst[name + " local"] = float(np.mean(core[post] == core[pre]))  # synapses within a core
        worst[name + " spread"] = float(
            np.mean([np.linalg.norm(pos[p] - pos[p].mean(0), axis=1).mean() for p in parts])
        )
    assert worst["z"] < 0.95 * worst["index"], worst
    assert worst["z local"] > 1.2 * worst["index local"], worst
    assert worst["z spread"] < worst["index spread"], worst
    state = {
        "liquid.w_in": np.ones((50, 4)),
        "liquid.w_rec": np.zeros((50, 50)),
        "liquid.positions": grid_positions(50),
    }
    g = liquid_graph({"neurons": 50}, state, "delta", 5, 0.01)
    np.testing.assert_array_equal(g.populations["liquid"].positions, grid_positions(50))


def test_partition_bisects_to_fewer_cores_that_still_fit(monkeypatch):
    """When the output axons force smaller cores, the partitioner's first estimate overshoots; the
    bisection after it finds fewer cores, and every core still keeps the chip's limits."""
    from nirc.frontend import liquid_graph
    from nirc.passes import partition
    from nirc.passes.base import CompileContext
    from nirc.passes.chip import chip_profile
    from nirc.passes.validate import check_core_limits

    cfg = LiquidConfig(neurons=3000, seed=2)
    w = liquid_mod._local_recurrent(cfg, _inhibitory(cfg, 2), np.random.default_rng(2))
    state = {"liquid.w_in": np.ones((3000, 4)), "liquid.w_rec": w, "liquid.positions": grid_positions(3000)}
    chip = chip_profile(max_output_axons=2100)
    cores = {}
    for steps in (0, partition.REFINE_STEPS):
        monkeypatch.setattr(partition, "REFINE_STEPS", steps)
        g = liquid_graph({"neurons": 3000}, state, "delta", 5, 0.01)
        ctx = CompileContext(target="fixedpoint", chip=chip)
        g = partition.Partition().run(g, ctx)
        cores[steps] = g.reports["partition"]["cores"]
        assert partition.max_output_axons(g.populations["liquid"].core, [w]) <= 2100
        g = partition.Place().run(g, ctx)
        assert check_core_limits(g, ctx) == []
    assert cores[partition.REFINE_STEPS] < cores[0], cores
