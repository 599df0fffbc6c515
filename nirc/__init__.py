"""nirc: compiler and runtime for neuromorphic (liquid-state-machine) robot controllers."""

__version__ = "0.1.0"
