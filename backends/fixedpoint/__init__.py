"""fixedpoint target: bit-accurate Loihi-1 CUBA cores (DESIGN §3) with the int8 host readout."""

from backends.fixedpoint.executor import FixedPointExecutor, load

__all__ = ["FixedPointExecutor", "load"]
