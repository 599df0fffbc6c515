"""The Loihi-1 CUBA numeric specification (DESIGN §3) as data: the one home of every Loihi-1 number.

The quantizer (``nirc.passes.quantize``), the artifact checks (``nirc.artifact``), the design
rules (``nirc.passes.validate``), liquid construction (``models.liquid``) and the integer cores
(``backends.fixedpoint``) import these names; none of them writes a Loihi-1 number itself.

Per timestep (DESIGN §3)::

    x = u·(DECAY_UNITY − (du + 1)) >> DECAY_SHIFT   (toward zero);  x += a << ACT_SHIFT
    u = x wrapped into (−U_WRAP, U_WRAP]            (a 24-bit register: ±U_MODULUS)
    y = v·(DECAY_UNITY − dv) >> DECAY_SHIFT         (toward zero)
    v = clip(y + u + (bias_mant << bias_exp), −V_LIMIT, V_LIMIT)
    s = v > (vth << VTH_SHIFT)

and the float correspondence ``δ_i = (du + 1)/4096``, ``δ_v = dv/4096``.
Core-size limits (neurons, axons, synaptic memory per core) are a chip profile, not numerics:
they live in ``nirc.passes.chip``.
"""

from __future__ import annotations

DECAY_SHIFT = 12  # decays are fractions of 2^12
DECAY_UNITY = 1 << DECAY_SHIFT  # 4096, the denominator of du and dv
DECAY_STEP = 1.0 / DECAY_UNITY  # 1/4096: the resolution of δ_i and δ_v
MIN_DECAY_I = DECAY_STEP  # the smallest current decay the cores represent (du = 0)
ACT_SHIFT = 6  # a[t] << 6 enters the current
VTH_SHIFT = 6  # vth << 6 is the voltage threshold
U_WRAP = 1 << 23  # u wraps beyond ±2^23 ...
U_MODULUS = 1 << 24  # ... by adding or subtracting 2^24
V_LIMIT = (1 << 23) - 1  # v saturates at ±(2^23 − 1)

DU_RANGE = (0, DECAY_UNITY - 1)
DV_RANGE = (0, DECAY_UNITY - 1)
VTH_MAX = (1 << 17) - 1
VTH_RANGE = (0, VTH_MAX)
BIAS_MANT_RANGE = (-4096, 4095)
BIAS_EXP_RANGE = (0, 7)
BIAS_EXP_MAX = BIAS_EXP_RANGE[1]
EXP_RANGE = (-8, 7)  # weight exponent of a connection
# weight mantissa ranges per sign mode (8-bit weights; a mixed-sign connection loses the lowest
# bit, so its mantissas are even)
WEIGHT_RANGES = {"mixed": (-256, 254), "excitatory": (0, 255), "inhibitory": (-255, 0)}
WEIGHT_MANT_BOUNDS = (min(r[0] for r in WEIGHT_RANGES.values()), max(r[1] for r in WEIGHT_RANGES.values()))

# integer population parameters and their ranges, as stored in a fixed-point artifact
INT_POP_RANGES = {
    "du": DU_RANGE,
    "dv": DV_RANGE,
    "vth": VTH_RANGE,
    "bias_mant": BIAS_MANT_RANGE,
    "bias_exp": BIAS_EXP_RANGE,
}


def sign_mode(weight, bias=None) -> str:
    """'mixed', 'excitatory' or 'inhibitory' from the signs of a connection's values (float or
    integer, dense or scipy sparse) and of its always-on bias channel; picks the mantissa range of
    :data:`WEIGHT_RANGES`."""
    import numpy as np

    w = weight.data if hasattr(weight, "tocsr") else np.asarray(weight)
    vals = [w] if bias is None else [w, np.asarray(bias)]
    has_pos = any(bool(np.any(x > 0)) for x in vals)
    has_neg = any(bool(np.any(x < 0)) for x in vals)
    if has_pos and has_neg:
        return "mixed"
    return "inhibitory" if has_neg else "excitatory"
