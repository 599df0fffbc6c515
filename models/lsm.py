"""The paper's controller: encoder → liquid → spike counts → MLP readout with the previous torque.

``train_lsm`` fits it on a dataset and returns the plain-data model of ``nirc.modelfile``.
The liquid is simulated by the float reference (``nirc.floatsim``, the same code that runs
compiled artifacts on the numpy target), so the features the readout is trained on are exactly
the deployed ones.

What the defaults are and why (measured through `nirc eval` on simulated iCub, default profile,
data seeds 0/7/3, and on the real Baxter recording; ratios to the best trivial baseline):

* the logged torque is τ[k] = τ_true[k] + n[k] with white measurement noise n, so persistence
  errs by 2σ² + var(Δτ_true). Nothing in the state predicts n[k−1], and the absolute torque is not
  learnable from a few dozen reaching segments (an MLP on the exact absolute state: test nMSE
  ≈ 0.9), so the readout can at best predict Δτ_true. Most of Δτ_true (50–90% of its variance) is
  the change of gravity torque G(q)·Δq, whose coefficient depends on the absolute configuration
  that delta spikes do not carry: even ridge or an MLP on the exact Δx reaches only 0.81–0.83 /
  1.0–1.15 / 0.90 (seeds 0/7/3, 1% noise) and 0.99–1.01 at 5% noise; on seed 7 the test segments
  reverse the sign of what the training segments teach for two joints;
* signed input synapses (``LiquidConfig.signed_input``: '+' channels excite, '−' channels inhibit,
  as in the paper's Fig. 2a) and an input-driven regime (w_in = 1, recurrent weights half the
  former ones, 256 neurons, P_input 0.25): with all-positive input weights of 0.08 the counts
  carried almost nothing of Δτ (old defaults: 1.07 / 1.06 / 1.45); with the new liquid the same
  readout reaches 0.91 / 1.00 / 0.98;
* the residual readout starts at persistence (``zero_init_output``: last layer zero, and the
  untrained state competes in early stopping) and learns slowly (lr 3e-4), and the validation
  tail is 25% of the training split (with 15%, seed 0's tail often showed no gain at all and
  early stopping kept persistence); these are the learning protocol's settings
  (``nirc.protocol``), which every learned baseline shares:
  0.91 / 0.98 / 0.96, real Baxter 0.96 (persistence 0.0096). Over training seeds 0–7 on data
  seed 7 the ratio spreads 0.975–1.008: the margin there is within the spread.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from models.liquid import Liquid, LiquidConfig, build_liquid
from models.readout import fit_mlp
from nirc import protocol
from nirc.encoding import Encoder, encode_episodes, encoder_from_config, encoder_params, encoder_spec
from nirc.errors import NircError
from nirc.floatsim import FloatConnection, FloatNetwork, FloatPopulation
from nirc.readout import readout_features


@dataclass
class TrainConfig:
    encoding: str = "delta"
    steps: int = 10  # T: chip timesteps per control sample
    liquid: LiquidConfig = field(default_factory=LiquidConfig)
    hidden: list[int] = field(default_factory=lambda: [128, 64])
    prev_torque: bool = True
    residual: bool = True  # output = previous torque + MLP (needs prev_torque)
    # the learning protocol's settings (nirc.protocol.Settings), shared with every learned baseline
    epochs: int = protocol.DEFAULT.epochs
    lr: float | None = None  # one readout learning rate; None: the protocol's (by target)
    weight_decay: float = protocol.DEFAULT.weight_decay
    patience: int = protocol.DEFAULT.patience  # early stopping: epochs without a better validation loss
    zero_init_output: bool = protocol.DEFAULT.zero_init_output  # start at persistence / the mean
    val_fraction: float = protocol.DEFAULT.val_fraction  # validation tail (early stopping, PSO)
    theta_quantile: float = 0.95  # |Δx| quantile that yields T spikes (delta encoder θ)
    rate_gain: float = 0.5
    seed: int = 0

    def settings(self) -> protocol.Settings:
        """The protocol settings of this run (the shared defaults unless overridden here)."""
        return replace(
            protocol.DEFAULT,
            val_fraction=float(self.val_fraction),
            epochs=self.epochs,
            weight_decay=float(self.weight_decay),
            patience=self.patience,
            zero_init_output=bool(self.zero_init_output),
        ).with_lr(self.lr)

    def readout_lr(self) -> float:
        """The learning rate used (the protocol's rule for this readout's target)."""
        return self.settings().lr(self.residual)

    def validate(self) -> None:
        encoder_spec(self.encoding)
        if int(self.steps) != self.steps or self.steps < 1:
            raise NircError(f"--steps must be an integer ≥ 1, got {self.steps}")
        if self.residual and not self.prev_torque:
            raise NircError("a residual readout needs the previous-torque input (use --no-residual)")
        if self.lr is not None and not (np.isfinite(self.lr) and self.lr > 0):
            raise NircError(f"readout learning rate must be > 0, got {self.lr}")
        self.settings().check()
        if any(int(h) != h or h < 1 for h in self.hidden):
            raise NircError(f"readout hidden sizes must be integers ≥ 1, got {list(self.hidden)}")
        if not 0 < self.theta_quantile <= 1:
            raise NircError(f"theta_quantile must be in (0, 1], got {self.theta_quantile}")
        if not (np.isfinite(self.rate_gain) and self.rate_gain > 0):
            raise NircError(f"rate_gain must be > 0, got {self.rate_gain}")
        self.liquid.validate(strict_paper_bounds=False)

    def encoder_params(self, theta: np.ndarray) -> dict:
        """The registry parameters of this config's encoder (``nirc.encoding.encoder_params``)."""
        return encoder_params(
            {"encoding": self.encoding, "rate_gain": self.rate_gain, "seed": self.seed}, theta
        )


def default_theta(
    x_norm: np.ndarray, episode: np.ndarray, train_end: int, steps: int, quantile: float
) -> np.ndarray:
    """Per-dimension delta threshold: a change at the ``quantile`` of |Δx| (train split) fires T spikes."""
    dx = np.diff(x_norm[:train_end], axis=0)
    same = episode[1:train_end] == episode[: train_end - 1]
    q = np.quantile(np.abs(dx[same]), quantile, axis=0)
    return np.maximum(q / steps, 1e-6)


def liquid_network(liq: Liquid, cfg: LiquidConfig, channels: int) -> FloatNetwork:
    """The float network of the liquid; per-neuron decays from ``liq`` where it has them."""
    return FloatNetwork(
        inputs={"input": channels},
        populations=[FloatPopulation("liquid", liq.w_rec.shape[0], cfg.lif_params(liq))],
        connections=[
            FloatConnection("input_to_liquid", "input", "liquid", liq.w_in),
            FloatConnection("liquid_to_liquid", "liquid", "liquid", liq.w_rec),
        ],
    )


def liquid_counts(
    net: FloatNetwork, encoder: Encoder, x_norm: np.ndarray, episode: np.ndarray, steps: int
) -> np.ndarray:
    """Spike counts [N, n] per sample; encoder and liquid restart at every episode start."""
    n = net.populations[0].size
    counts = np.zeros((len(x_norm), n))
    for s, e, raster in encode_episodes(encoder, x_norm, episode):
        spikes = net.run({"input": raster}, net.initial_state())["spikes/liquid"]
        counts[s:e] = spikes.reshape(e - s, steps, n).sum(1)
    return counts


CALIBRATION_STEPS = 2000  # chip steps of the compiler's calibration run


def calibration_raster(model: dict, ds) -> np.ndarray:
    """The encoded start of the training data, for the compiler's calibration run."""
    cfg = model["config"]
    norm = model["norm"]
    n = min(ds.train_end, CALIBRATION_STEPS // int(cfg["steps"]))
    x = (ds.x[:n] - norm["x_mean"]) / norm["x_std"]
    enc = encoder_from_config(cfg, x.shape[1], model["encoder"]["theta"])
    r = enc.encode(x)
    return r.astype(np.uint8) if enc.input_kind == "spikes" else r.astype(np.float32)


def train_lsm(ds, cfg: TrainConfig, progress: bool = True, history: dict | None = None) -> dict:
    """Fit the LSM controller on ``ds``; returns the model dict of ``nirc.modelfile`` (not yet saved)."""
    from tqdm import tqdm

    cfg.validate()
    settings = cfg.settings()
    t0 = time.perf_counter()
    norm = protocol.normalization(ds)
    x_norm = protocol.normalized_state(ds, norm)
    dims = x_norm.shape[1]
    theta = default_theta(x_norm, ds.episode, ds.train_end, cfg.steps, cfg.theta_quantile)
    encoder = Encoder(cfg.encoding, dims, cfg.steps, **cfg.encoder_params(theta))
    liq = build_liquid(cfg.liquid, encoder.channels)
    net = liquid_network(liq, cfg.liquid, encoder.channels)
    counts = liquid_counts(net, encoder, x_norm, ds.episode, cfg.steps)
    t_feat = time.perf_counter() - t0
    p = protocol.prepare(ds, readout_features(counts), cfg.prev_torque, cfg.residual, settings)
    tr, va = p.tr, p.va
    bar = tqdm(total=cfg.epochs, desc="readout", unit="epoch", disable=not progress, leave=False)
    fit = fit_mlp(
        p.z[tr],
        p.y[tr],
        p.z[va],
        p.y[va],
        hidden=list(cfg.hidden),
        residual=p.residual,
        settings=settings,
        seed=cfg.seed,
        progress=bar,
    )
    bar.close()
    spec = p.spec(fit.layers)
    val_nmse = p.val_nmse_per_joint(ds, spec(counts[va], p.prev[va]))
    norm, feat_mean, feat_std = p.norm, p.feat_mean, p.feat_std
    state = {
        "liquid.w_in": liq.w_in,
        "liquid.w_rec": liq.w_rec,
        "liquid.positions": liq.positions,
        "liquid.inhibitory": liq.inhibitory,
    }
    for q in ("delta_i", "delta_v"):  # per-neuron parameters of a heterogeneous liquid
        if getattr(liq, q) is not None:
            state[f"liquid.{q}"] = np.asarray(getattr(liq, q), dtype=np.float64)
    for k, (w, b) in enumerate(fit.layers):
        state[f"readout.{k}.weight"], state[f"readout.{k}.bias"] = w, b
    hist = dict(history or {})
    hist.update(
        {
            "train_loss": fit.train_loss,
            "val_loss": fit.val_loss,
            "best_epoch": fit.best_epoch,
            "val_nmse": val_nmse.tolist(),
            "val_nmse_mean": float(val_nmse.mean()),
            "mean_spikes_per_sample": float(counts.sum(1).mean()),
            "feature_seconds": t_feat,
            "train_seconds": time.perf_counter() - t0,
        }
    )
    cfg_d = asdict(cfg)
    cfg_d["lr"] = cfg.readout_lr()
    cfg_d["readout"] = {"hidden": list(cfg.hidden), "prev_torque": cfg.prev_torque, "residual": cfg.residual}
    cfg_d.update(
        {
            "plant": ds.meta.get("plant", ""),
            "joints": list(ds.meta.get("joints", [])),
            "dof": ds.dof,
            "dt": float(ds.dt),
            "liquid": cfg.liquid.as_dict(),
        }
    )
    return {
        "config": cfg_d,
        "state": state,
        "norm": {**norm, "feat_mean": feat_mean, "feat_std": feat_std},
        "encoder": {"theta": theta},
        "history": hist,
    }
