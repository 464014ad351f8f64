"""Vessel model by name, so every node builds the same model from one parameter."""

from __future__ import annotations

from pathlib import Path

from msv_model.base import VesselModel
from msv_model.params import load_yaml


def make_vessel(name: str) -> VesselModel:
    """Build the named vessel model (``cybership2``, ``mariner``) or one from a YAML file of either kind.

    A YAML file chooses its model by its ``name:`` key (a copy of ``cybership2.yaml`` with other numbers is
    still a CyberShip II).
    """
    is_file = Path(name).suffix in (".yaml", ".yml")
    kind = str(load_yaml(name).get("name", "")) if is_file else name
    kind = kind.lower()
    if kind.startswith("cybership"):
        from msv_model.cybership2 import CyberShip2

        return CyberShip2(name if is_file else "cybership2")  # type: ignore[return-value]
    if kind.startswith("mariner"):
        from msv_model.mariner import Mariner, load_mariner_params

        return Mariner(load_mariner_params(name) if is_file else None)
    raise ValueError(f"unknown vessel {name!r}: expected 'cybership2' or 'mariner' (or a YAML file of either)")
