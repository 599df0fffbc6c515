"""The float64 reference network simulation lives in the core (``nirc.floatsim``) because the
compiler's calibration runs it too; the numpy backend executes artifacts with it."""

from nirc.floatsim import FloatConnection, FloatNetwork, FloatPopulation, FloatState

__all__ = ["FloatConnection", "FloatNetwork", "FloatPopulation", "FloatState"]
