"""onnx target: the artifact's ONNX program (``model.onnx``) run by onnxruntime."""

from backends.onnx.executor import OnnxExecutor, load

__all__ = ["OnnxExecutor", "load"]
