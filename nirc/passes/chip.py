"""Chip profiles: the resource limits of DESIGN §3, overridable from the command line."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace

from nirc.errors import NircError


@dataclass(frozen=True)
class ChipProfile:
    name: str = "loihi1"
    max_neurons_per_core: int = 1024
    max_input_axons: int = 4096  # distinct presynaptic sources per core
    max_output_axons: int = 4096
    synaptic_memory_bytes: int = 128 * 1024
    bits_per_synapse: int = 24  # nirc's approximation of Loihi's synapse encoding
    max_cores: int = 128  # per chip
    max_chips: int = 64  # a multi-chip system (Intel's Pohoiki Beach board: 64 Loihi chips)

    def as_dict(self) -> dict:
        return asdict(self)

    @property
    def chip_mesh(self) -> tuple[int, int]:
        """Width and height of one chip's core mesh (near-square: 128 cores → 12 × 11)."""
        w = max(1, math.ceil(math.sqrt(self.max_cores)))
        return w, max(1, -(-self.max_cores // w))

    def chips_for(self, cores: int) -> int:
        return max(1, -(-int(cores) // self.max_cores))

    @property
    def max_synapses_per_core(self) -> int:
        return self.synaptic_memory_bytes * 8 // self.bits_per_synapse


CHIPS = {"loihi1": ChipProfile()}


def chip_profile(name: str = "loihi1", **overrides: int | None) -> ChipProfile:
    if name not in CHIPS:
        raise NircError(f"unknown chip {name!r}; known chips: {', '.join(CHIPS)}")
    over = {k: int(v) for k, v in overrides.items() if v is not None}
    for k, v in over.items():
        if v < 1:
            raise NircError(f"--{k.replace('_', '-')} must be ≥ 1, got {v}")
    return replace(CHIPS[name], **over)
