"""The plant names: the one list of simulated arms (``runtime/plant.py`` defines each one's model;
the CLI's choices and the evaluators read the names here, without importing the runtime)."""

from __future__ import annotations

PLANT_NAMES: tuple[str, ...] = ("icub", "baxter")
"""Every simulated plant, in the order commands list and run them."""
