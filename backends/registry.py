"""Pick the executor package for an artifact's target (imports only the one needed)."""

from __future__ import annotations

import importlib

from nirc.artifact import Artifact
from nirc.errors import NircError

PACKAGES = {
    "numpy": "backends.numpy",
    "torch": "backends.torch",
    "fixedpoint": "backends.fixedpoint",
    "onnx": "backends.onnx",
}


def load_executor(art: Artifact, **options):
    try:
        pkg = PACKAGES[art.target]
    except KeyError:
        raise NircError(f"{art.path}: no executor for target {art.target!r}") from None
    return importlib.import_module(pkg).load(art, **options)
