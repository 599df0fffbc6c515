"""numpy target: float64 reference executor."""

from backends.numpy.executor import NumpyExecutor, load

__all__ = ["NumpyExecutor", "load"]
