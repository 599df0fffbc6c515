"""The readout of DESIGN §2 (host side), written once: features → normalized input → MLP → torque.

    f  = readout_features(counts)                           today: the window population's counts
    z0 = [(f − μ_f)/σ_f, (τ_prev − μ_τ)/σ_τ]                (τ_prev only with prev_torque on)
    z_{l+1} = relu(W_l z_l + b_l)  (linear last layer)
    τ̂ = z_L·σ_τ + μ_τ                     (direct)
    τ̂ = τ_prev + z_L·σ_Δ                   (residual: the MLP predicts the change, scaled by the
                                             training split's per-joint std of τ[k] − τ[k−1])

The equations are written with Python operators and two namespace functions (``concat``,
``relu``), so the same code runs on numpy arrays (host program, float backends), torch tensors
(training, :mod:`models.readout`) and symbolic values (the ONNX export builds its graph by
running :func:`forward` on them). The int8 program (:mod:`nirc.readout_int8`) replaces only the
MLP; the features, normalization and output stage come from here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

NUMPY = SimpleNamespace(
    concat=lambda xs: np.concatenate(xs, axis=-1),
    relu=lambda z: np.maximum(z, 0.0),
)


def torch_namespace() -> SimpleNamespace:
    """The two functions for torch tensors (torch imported only when asked)."""
    import torch

    return SimpleNamespace(concat=lambda xs: torch.cat(xs, dim=-1), relu=torch.relu)


PREV_TORQUE_MODES = ("none", "applied", "feedforward")
"""What a model takes as its previous-torque input: nothing, the torque applied at the previous control
step, or its own previous feedforward output (the loop's modes, ``runtime/loop.py``). A host section
records one of these, or (files written before the modes) a bool: True is ``applied``."""
READOUT_BASES = ("none", "rnea")
"""What the host adds to the readout's output (a host section's ``base``): nothing, or nominal RNEA."""


def takes_prev_torque(value: Any) -> bool:
    """Whether a recorded ``prev_torque`` (a mode of :data:`PREV_TORQUE_MODES` or a bool) feeds the
    previous torque into the readout."""
    return value != "none" if isinstance(value, str) else bool(value)


def readout_features(counts: Any) -> Any:
    """The readout's feature vector per sample: today the window population's spike counts.

    The one place that assembles features (the skip path of the learning issue adds the input
    channels' counts here); the previous torque is not a feature, it joins in
    :meth:`ReadoutSpec.normalized_input`."""
    return counts


def mlp_activations(layers: list[tuple[Any, Any]], z: Any, ns: Any = NUMPY) -> list[Any]:
    """Input of every layer and the output: [z_0, z_1, ..., z_L]. ReLU hidden layers, linear last."""
    acts = [z]
    for k, (w, b) in enumerate(layers):
        z = z @ w.T + b
        if k < len(layers) - 1:
            z = ns.relu(z)
        acts.append(z)
    return acts


def mlp_forward(layers: list[tuple[Any, Any]], z: Any, ns: Any = NUMPY) -> Any:
    """ReLU MLP; ``layers`` is a list of (W [out, in], b [out]); the last layer is linear."""
    return mlp_activations(layers, z, ns)[-1]


def mlp_macs(layers: list[tuple[np.ndarray, np.ndarray]]) -> int:
    """Multiply-accumulates of one readout evaluation."""
    return int(sum(w.size for w, _ in layers))


@dataclass
class ReadoutSpec:
    """Everything the host needs to turn spike counts into torque."""

    layers: list[tuple[np.ndarray, np.ndarray]]
    feat_mean: np.ndarray
    feat_std: np.ndarray
    tau_mean: np.ndarray
    tau_std: np.ndarray
    prev_torque: bool
    residual: bool
    delta_std: np.ndarray | None = None  # σ_Δ, needed when residual

    def normalized_input(self, features: Any, prev_tau: Any, ns: Any = NUMPY) -> Any:
        """z0 of the module docstring, from assembled features (:func:`readout_features`)."""
        f = (features - self.feat_mean) / self.feat_std
        if not self.prev_torque:
            return f
        return ns.concat([f, (prev_tau - self.tau_mean) / self.tau_std])

    def output(self, out_norm: Any, prev_tau: Any) -> Any:
        """Residual connection and de-normalization of the last layer's output."""
        if self.residual:
            return prev_tau + out_norm * self.delta_std
        return out_norm * self.tau_std + self.tau_mean

    def forward(self, counts: Any, prev_tau: Any, ns: Any = NUMPY, mlp: Any = None) -> Any:
        """The whole readout; ``mlp`` (z0 → z_L) replaces the float MLP (the int8 program)."""
        z0 = self.normalized_input(readout_features(counts), prev_tau, ns)
        out = mlp_forward(self.layers, z0, ns) if mlp is None else mlp(z0)
        return self.output(out, prev_tau)

    @classmethod
    def from_host(cls, host: dict, array: Callable[[str], np.ndarray]) -> ReadoutSpec:
        """The readout an artifact's host program stores: ``host`` is the manifest's host section,
        ``array(name)`` returns the artifact array ``host/<name>``."""
        layers = [
            (array(f"readout/{k}/weight"), array(f"readout/{k}/bias"))
            for k in range(int(host["readout_layers"]))
        ]
        return cls(
            layers,
            array("feat_mean"),
            array("feat_std"),
            array("tau_mean"),
            array("tau_std"),
            takes_prev_torque(host["prev_torque"]),
            bool(host["residual"]),
            array("delta_std"),
        )

    # numpy conveniences (float64)
    def inputs(self, counts: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        """z0 from spike counts (features assembled here)."""
        prev = np.asarray(prev_tau, np.float64)
        return self.normalized_input(readout_features(np.asarray(counts, np.float64)), prev)

    def finish(self, out_norm: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        return self.output(np.asarray(out_norm, np.float64), np.asarray(prev_tau, np.float64))

    def __call__(self, counts: np.ndarray, prev_tau: np.ndarray) -> np.ndarray:
        return self.forward(np.asarray(counts, np.float64), np.asarray(prev_tau, np.float64))
