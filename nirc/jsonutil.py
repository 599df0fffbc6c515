"""Plain-JSON conversion shared by manifests, reports and results files."""

from __future__ import annotations

import json
import math
import os
from typing import Any

import numpy as np


def plain(obj: Any) -> Any:
    """numpy → Python, recursively; non-finite floats become None (strict JSON has no NaN/inf)."""
    if isinstance(obj, dict):
        return {str(k): plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return plain(obj.tolist())
    if isinstance(obj, np.bool_ | bool):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating | float):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as strict, indented JSON, atomically (the results files of the commands)."""
    from nirc.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(plain(obj), indent=2, allow_nan=False) + "\n")
