"""Pick the executor package for an artifact's target (imports only the one needed).

The package of each target is named by its record in :mod:`nirc.targets`."""

from __future__ import annotations

import importlib

from nirc.artifact import Artifact
from nirc.errors import NircError
from nirc.targets import TARGETS, target_spec


def load_executor(art: Artifact, **options):
    if art.target not in TARGETS:
        raise NircError(f"{art.path}: no executor for target {art.target!r}")
    return importlib.import_module(TARGETS[art.target].executor).load(art, **options)


def backend_missing(target: str) -> str | None:
    """Why ``target``'s executor package cannot run here, or None when it can."""
    pkg = target_spec(target).executor
    try:
        mod = importlib.import_module(pkg)
    except ImportError as e:
        return f"backend not importable ({e})"
    if not callable(getattr(mod, "load", None)):
        return f"backend package {pkg} has no load() yet"
    return None
