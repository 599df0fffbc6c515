"""The paper's controller: encoder → liquid → spike counts → MLP readout with the previous torque.

``train_lsm`` fits it on a dataset and returns the plain-data model of ``nirc.modelfile``.
The liquid is simulated by the numpy reference backend (the same code that runs compiled
artifacts), so the features the readout is trained on are exactly the deployed ones.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import numpy as np

from nirc.floatsim import FloatConnection, FloatNetwork, FloatPopulation
from models.liquid import Liquid, LiquidConfig, build_liquid
from models.readout import fit_mlp
from nirc.encoding import ENCODINGS, Encoder
from nirc.errors import NircError
from nirc.readout import ReadoutSpec


@dataclass
class TrainConfig:
    encoding: str = "delta"
    steps: int = 10  # T: chip timesteps per control sample
    liquid: LiquidConfig = field(default_factory=LiquidConfig)
    hidden: list[int] = field(default_factory=lambda: [128, 64])
    prev_torque: bool = True
    residual: bool = True  # output = previous torque + MLP (needs prev_torque)
    epochs: int = 300
    lr: float = 2e-3
    val_fraction: float = 0.15  # validation tail of the training split (early stopping, PSO)
    theta_quantile: float = 0.95  # |Δx| quantile that yields T spikes (delta encoder θ)
    rate_gain: float = 0.5
    seed: int = 0

    def validate(self) -> None:
        if self.encoding not in ENCODINGS:
            raise NircError(f"unknown encoding {self.encoding!r}; valid: {', '.join(ENCODINGS)}")
        if self.steps < 1:
            raise NircError(f"--steps must be ≥ 1, got {self.steps}")
        if self.residual and not self.prev_torque:
            raise NircError("a residual readout needs the previous-torque input (use --no-residual)")
        if not 0 < self.val_fraction < 0.5:
            raise NircError(f"val_fraction must be in (0, 0.5), got {self.val_fraction}")
        self.liquid.validate(strict_paper_bounds=False)


def _sample_mask(ds) -> tuple[np.ndarray, np.ndarray]:
    """Train and validation sample indices: k < train_end with a previous sample in the same episode."""
    k = np.arange(1, ds.train_end)
    k = k[ds.episode[k] == ds.episode[k - 1]]
    n_val = max(1, int(round(len(k) * 0.15)))
    return k[:-n_val], k[-n_val:]


def normalization(ds) -> dict[str, np.ndarray]:
    x = ds.x[: ds.train_end]
    tau = ds.tau[: ds.train_end]
    return {"x_mean": x.mean(0), "x_std": np.maximum(x.std(0), 1e-9),
            "tau_mean": tau.mean(0), "tau_std": np.maximum(tau.std(0), 1e-9)}


def default_theta(x_norm: np.ndarray, episode: np.ndarray, train_end: int, steps: int, quantile: float
                  ) -> np.ndarray:
    """Per-dimension delta threshold: a change at the ``quantile`` of |Δx| (train split) fires T spikes."""
    dx = np.diff(x_norm[:train_end], axis=0)
    same = episode[1:train_end] == episode[: train_end - 1]
    q = np.quantile(np.abs(dx[same]), quantile, axis=0)
    return np.maximum(q / steps, 1e-6)


def liquid_network(liq: Liquid, cfg: LiquidConfig, channels: int) -> FloatNetwork:
    return FloatNetwork(
        inputs={"input": channels},
        populations=[FloatPopulation("liquid", liq.w_rec.shape[0], cfg.lif_params())],
        connections=[FloatConnection("input_to_liquid", "input", "liquid", liq.w_in),
                     FloatConnection("liquid_to_liquid", "liquid", "liquid", liq.w_rec)],
    )


def liquid_counts(net: FloatNetwork, encoder: Encoder, x_norm: np.ndarray, episode: np.ndarray,
                  steps: int) -> np.ndarray:
    """Spike counts [N, n] per sample; encoder and liquid restart at every episode start."""
    n = net.populations[0].size
    counts = np.zeros((len(x_norm), n))
    starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    ends = np.r_[starts[1:], len(x_norm)]
    for s, e in zip(starts, ends, strict=True):
        encoder.reset()
        state = net.initial_state()
        raster = encoder.encode(x_norm[s:e])
        spikes = net.run({"input": raster}, state)["spikes/liquid"]
        counts[s:e] = spikes.reshape(e - s, steps, n).sum(1)
    return counts


def readout_inputs(counts, prev_tau, norm, feat_mean, feat_std, prev_torque: bool) -> np.ndarray:
    f = (counts - feat_mean) / feat_std
    if not prev_torque:
        return f
    return np.concatenate([f, (prev_tau - norm["tau_mean"]) / norm["tau_std"]], axis=1)


def train_lsm(ds, cfg: TrainConfig, progress: bool = True, history: dict | None = None) -> dict:
    """Fit the LSM controller on ``ds``; returns the model dict of ``nirc.modelfile`` (not yet saved)."""
    from tqdm import tqdm

    cfg.validate()
    t0 = time.perf_counter()
    norm = normalization(ds)
    x_norm = (ds.x - norm["x_mean"]) / norm["x_std"]
    dims = x_norm.shape[1]
    theta = default_theta(x_norm, ds.episode, ds.train_end, cfg.steps, cfg.theta_quantile)
    encoder = Encoder(cfg.encoding, dims, cfg.steps, theta, cfg.rate_gain, seed=cfg.seed)
    liq = build_liquid(cfg.liquid, encoder.channels)
    net = liquid_network(liq, cfg.liquid, encoder.channels)
    counts = liquid_counts(net, encoder, x_norm, ds.episode, cfg.steps)
    t_feat = time.perf_counter() - t0
    tr, va = _sample_mask(ds)
    feat_mean = counts[tr].mean(0)
    feat_std = np.where(counts[tr].std(0) > 1e-9, counts[tr].std(0), 1.0)
    prev = ds.prev_tau
    z = readout_inputs(counts, prev, norm, feat_mean, feat_std, cfg.prev_torque)
    norm["delta_std"] = np.maximum((ds.tau[tr] - prev[tr]).std(0), 1e-12)
    if cfg.residual:
        y = (ds.tau - prev) / norm["delta_std"]
    else:
        y = (ds.tau - norm["tau_mean"]) / norm["tau_std"]
    bar = tqdm(total=cfg.epochs, desc="readout", unit="epoch", disable=not progress, leave=False)
    fit = fit_mlp(z[tr], y[tr], z[va], y[va], hidden=cfg.hidden, epochs=cfg.epochs, lr=cfg.lr,
                  seed=cfg.seed, progress=bar)
    bar.close()
    spec = ReadoutSpec(fit.layers, feat_mean, feat_std, norm["tau_mean"], norm["tau_std"],
                       cfg.prev_torque, cfg.residual, norm["delta_std"])
    pred_va = spec(counts[va], prev[va])
    var = ds.tau[: ds.train_end].var(0)
    val_nmse = (((pred_va - ds.tau[va]) ** 2).mean(0) / var)
    state = {"liquid.w_in": liq.w_in, "liquid.w_rec": liq.w_rec, "liquid.positions": liq.positions,
             "liquid.inhibitory": liq.inhibitory}
    for k, (w, b) in enumerate(fit.layers):
        state[f"readout.{k}.weight"], state[f"readout.{k}.bias"] = w, b
    hist = dict(history or {})
    hist.update({"train_loss": fit.train_loss, "val_loss": fit.val_loss, "best_epoch": fit.best_epoch,
                 "val_nmse": val_nmse.tolist(), "val_nmse_mean": float(val_nmse.mean()),
                 "mean_spikes_per_sample": float(counts.sum(1).mean()),
                 "feature_seconds": t_feat, "train_seconds": time.perf_counter() - t0})
    cfg_d = asdict(cfg)
    cfg_d["readout"] = {"hidden": list(cfg.hidden), "prev_torque": cfg.prev_torque, "residual": cfg.residual}
    cfg_d.update({"plant": ds.meta.get("plant", ""), "joints": list(ds.meta.get("joints", [])),
                  "dof": ds.dof, "dt": float(ds.dt), "liquid": cfg.liquid.as_dict()})
    return {"config": cfg_d, "state": state,
            "norm": {**norm, "feat_mean": feat_mean, "feat_std": feat_std},
            "encoder": {"theta": theta}, "history": hist}
