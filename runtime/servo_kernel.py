"""The joint servo's arithmetic of :meth:`runtime.plant.Simulator.servo`, compiled.

Per 1 kHz step the servo computes ``t = τ_ff + Kp·(q_ref − q) + Kd·(q̇_ref − q̇)`` and
``c = clip(t, −lim, lim)`` for a handful of joints. As numpy expressions on arrays of 7 that is
about ten small-array operations, ~2–3× the cost of MuJoCo's step itself, and the closed loop runs
ten of them per control period. Here it is one compiled call with the same IEEE operations in the
same order (no fast-math, so no reassociation or fused multiply-adds): the same floats, NaN
passed on as ``np.clip`` does (a NaN command counts as clipped, as ``c != t`` says there).
``tests/test_plants.py`` checks it against the numpy expressions.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def pd_command(tau_ff, kp, kd, q_ref, qd_ref, qpos, qvel, lim, ctrl, acc):
    """Write ``c`` into ``ctrl``, add it to ``acc``; return whether any joint was clipped."""
    clipped = False
    for j in range(ctrl.shape[0]):
        t = tau_ff[j] + kp[j] * (q_ref[j] - qpos[j]) + kd[j] * (qd_ref[j] - qvel[j])
        c = t
        if c < -lim[j]:
            c = -lim[j]
        if c > lim[j]:
            c = lim[j]
        clipped |= c != t
        ctrl[j] = c
        acc[j] += c
    return clipped


def warm_up() -> None:
    """Load (or compile) the kernel before a timed run."""
    z = np.zeros(1)
    pd_command(z, z, z, z, z, z, z, z, np.zeros(1), np.zeros(1))
