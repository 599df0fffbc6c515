"""The int8 host readout program. The quantizer runs at compile time, so the program lives in
the core (``nirc.readout_int8``); this backend executes it."""

from nirc.readout_int8 import (
    QuantReadout,
    quantize_input,
    quantize_readout,
    readout_macs,
    run_readout,
    run_readout_int,
)

__all__ = [
    "QuantReadout",
    "quantize_input",
    "quantize_readout",
    "readout_macs",
    "run_readout",
    "run_readout_int",
]
