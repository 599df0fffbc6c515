"""Compiler pass protocol: each pass does one thing, declares what it requires and ensures,
and attaches its report to ``graph.reports[name]``. ``NIRC_DEBUG=1`` dumps the IR after each."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from typing import Any, Protocol

from nirc.ir import Graph


@dataclass
class CompileContext:
    target: str
    chip: Any = None  # nirc.passes.chip.ChipProfile
    calibration: dict[str, Any] = field(default_factory=dict)  # raster, float traces
    warnings: list[str] = field(default_factory=list)
    done: set[str] = field(default_factory=set)  # properties ensured so far


class Pass(Protocol):
    name: str
    requires: frozenset[str]
    ensures: frozenset[str]

    def run(self, graph: Graph, ctx: CompileContext) -> Graph: ...


def run_passes(graph: Graph, passes: list[Pass], ctx: CompileContext) -> Graph:
    for p in passes:
        missing = p.requires - ctx.done
        if missing:
            raise RuntimeError(f"pass {p.name} requires {sorted(missing)}, not ensured by earlier passes")
        graph = p.run(graph, ctx)
        ctx.done |= p.ensures
        if os.environ.get("NIRC_DEBUG") == "1":
            print(f"--- IR after pass {p.name} ---\n{graph.summary()}", file=sys.stderr)
    return graph
