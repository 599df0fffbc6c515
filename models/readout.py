"""Training of the MLP readout (and of the MLP baselines, which use the same code) with torch.

The forward equations are those of ``nirc.readout`` (ReLU hidden layers, linear output);
training is Adam on MSE in normalized torque units with early stopping on a validation tail.

``zero_last`` starts the last layer at zero: the untrained network outputs 0, i.e. for the LSM's
residual readout exactly the previous torque (persistence). The untrained state then competes in
early stopping like any epoch, so a fit that never beats persistence on the validation tail
returns persistence rather than whatever the first epoch reached.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


def make_mlp(n_in: int, hidden: list[int], n_out: int) -> nn.Sequential:
    mods: list[nn.Module] = []
    last = n_in
    for h in hidden:
        mods += [nn.Linear(last, h), nn.ReLU()]
        last = h
    mods.append(nn.Linear(last, n_out))
    return nn.Sequential(*mods)


def mlp_layers(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    """The (W, b) list of ``nirc.readout.mlp_forward``, float64."""
    return [
        (m.weight.detach().double().numpy().copy(), m.bias.detach().double().numpy().copy())
        for m in net
        if isinstance(m, nn.Linear)
    ]


@dataclass
class FitResult:
    layers: list[tuple[np.ndarray, np.ndarray]]
    train_loss: list[float]
    val_loss: list[float]
    best_epoch: int
    best_val: float


def fit_mlp(
    z_train: np.ndarray,
    y_train: np.ndarray,
    z_val: np.ndarray,
    y_val: np.ndarray,
    *,
    hidden: list[int],
    epochs: int = 300,
    lr: float = 2e-3,
    weight_decay: float = 1e-5,
    batch: int = 256,
    patience: int = 30,
    seed: int = 0,
    progress=None,
    zero_last: bool = False,
) -> FitResult:
    """Adam on MSE; keeps the weights of the epoch with the lowest validation loss.

    With ``zero_last`` the last layer starts at zero and the untrained network is a candidate
    too (``best_epoch`` −1 when no epoch beat it).
    """
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    net = make_mlp(z_train.shape[1], list(hidden), y_train.shape[1]).double()
    zt, yt = torch.from_numpy(np.ascontiguousarray(z_train)), torch.from_numpy(np.ascontiguousarray(y_train))
    zv, yv = torch.from_numpy(np.ascontiguousarray(z_val)), torch.from_numpy(np.ascontiguousarray(y_val))
    best = (float("inf"), 0, [p.detach().clone() for p in net.parameters()])
    if zero_last:
        with torch.no_grad():
            net[-1].weight.zero_()
            net[-1].bias.zero_()
            v0 = float(((net(zv) - yv) ** 2).mean()) if len(zv) else float((yt**2).mean())
        best = (v0, -1, [p.detach().clone() for p in net.parameters()])
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    tl, vl = [], []
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=epochs)
    for epoch in range(epochs):
        net.train()
        perm = torch.randperm(len(zt), generator=g)
        total = 0.0
        for k in range(0, len(zt), batch):
            idx = perm[k : k + batch]
            opt.zero_grad()
            loss = ((net(zt[idx]) - yt[idx]) ** 2).mean()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        sched.step()
        net.eval()
        with torch.no_grad():
            v = float(((net(zv) - yv) ** 2).mean()) if len(zv) else total / len(zt)
        tl.append(total / len(zt))
        vl.append(v)
        if v < best[0]:
            best = (v, epoch, [p.detach().clone() for p in net.parameters()])
        if progress is not None:
            progress.set_postfix(val=f"{v:.4g}", refresh=False)
            progress.update(1)
        if epoch - best[1] > patience:
            break
    with torch.no_grad():
        for p, b in zip(net.parameters(), best[2], strict=True):
            p.copy_(b)
    return FitResult(mlp_layers(net), tl, vl, best[1], best[0])
