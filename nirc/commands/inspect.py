"""`nirc inspect`: an artifact's populations, connections, cores, quantization and energy."""

from __future__ import annotations

import json

from nirc.artifact import load_artifact
from nirc.inspect import inspect_dict, inspect_text


def run_inspect_command(artifact: str, as_json: bool = False) -> None:
    art = load_artifact(artifact)
    print(json.dumps(inspect_dict(art), indent=2) if as_json else inspect_text(art))
