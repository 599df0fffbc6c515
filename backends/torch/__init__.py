"""torch target: float32/float64 executor, batched over independent streams, on the GPU when present."""

from backends.torch.executor import TorchExecutor, load

__all__ = ["TorchExecutor", "load"]
