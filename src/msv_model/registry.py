"""Vessel models by name: one mapping, name -> factory, through which every node and runner builds its model.

``make_vessel(vessel)`` takes what a ``vessel`` parameter holds:

- a registered name (``cybership2``, ``mariner``, or one a plug-in registered): its bundled parameters;
- a YAML parameter file (``.yaml`` / ``.yml``): its ``model:`` key names the registered factory (else its
  ``name:`` key does), which is given the file: a copy of ``cybership2.yaml`` with other numbers is still a
  CyberShip II.

A new vessel is a module with a model class (:class:`~msv_model.base.VesselModel`: dynamics, wind force and its
actuator layout) and one registry entry, either in code, ``register_vessel("toy", factory)``, or, for a
package installed beside this one, an entry point in the group ``msv_gnc.vessels`` naming the factory
(``toy = my_package.toy:make_toy``), which the registry loads when the name is first asked for. A factory takes
the YAML path or ``None`` (its bundled parameters) and returns the model. Nodes then check the capabilities
they need (:mod:`msv_model.capabilities`) and refuse a vessel that lacks them, naming what is missing.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from msv_model.base import VesselModel
from msv_model.params import load_yaml

#: a vessel factory: the YAML parameter file (or None: the bundled parameters) -> the model
VesselFactory = Callable[[str | None], VesselModel]

#: the entry-point group a plug-in package registers its vessels in
ENTRY_POINT_GROUP = "msv_gnc.vessels"


def _cybership2(path: str | None) -> VesselModel:
    from msv_model.cybership2 import CyberShip2

    return CyberShip2(path or "cybership2")


def _mariner(path: str | None) -> VesselModel:
    from msv_model.mariner import Mariner, load_mariner_params

    return Mariner(load_mariner_params(path) if path else None)


_VESSELS: dict[str, VesselFactory] = {"cybership2": _cybership2, "mariner": _mariner}
_lock = threading.Lock()
_entry_points_loaded = False


def register_vessel(name: str, factory: VesselFactory, replace: bool = False) -> None:
    """Make ``factory`` the vessel ``name`` (lower case; ValueError if taken, unless ``replace``)."""
    key = name.lower()
    if not key or Path(key).suffix in (".yaml", ".yml"):
        raise ValueError(f"vessel name {name!r}: must be non-empty and not a file name")
    with _lock:
        if key in _VESSELS and not replace and _VESSELS[key] is not factory:
            raise ValueError(f"vessel {key!r} is already registered")
        _VESSELS[key] = factory


def unregister_vessel(name: str) -> None:
    """Remove the vessel ``name`` (KeyError if it is not registered)."""
    with _lock:
        del _VESSELS[name.lower()]


def _load_entry_points() -> None:
    global _entry_points_loaded
    with _lock:
        if _entry_points_loaded:
            return
        _entry_points_loaded = True
        found = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
    for ep in found:
        if ep.name.lower() not in _VESSELS:
            register_vessel(ep.name, ep.load())


def vessel_names() -> tuple[str, ...]:
    """The registered vessel names (with those of installed plug-ins), sorted."""
    _load_entry_points()
    with _lock:
        return tuple(sorted(_VESSELS))


def factory_of(name: str) -> VesselFactory:
    """The factory of the registered vessel ``name`` (ValueError naming the registered ones if unknown)."""
    key = name.lower()
    if key not in _VESSELS:
        _load_entry_points()
    with _lock:
        factory = _VESSELS.get(key)
        known = sorted(_VESSELS)
    if factory is None:
        raise ValueError(f"unknown vessel {name!r}: registered vessels are {', '.join(known)} (or give a YAML file "
                         "whose 'model:' or 'name:' key is one of them)")
    return factory


def make_vessel(vessel: str) -> VesselModel:
    """Build the vessel model named by ``vessel``: a registered name or a YAML parameter file (module
    docstring). ValueError for an unknown name or a file that names no registered vessel."""
    if Path(vessel).suffix not in (".yaml", ".yml"):
        return factory_of(vessel)(None)
    doc = load_yaml(vessel)
    kind = str(doc.get("model") or doc.get("name") or "")
    if not kind:
        raise ValueError(f"vessel file {vessel}: needs a 'model:' (or 'name:') key naming a registered vessel")
    try:
        factory = factory_of(kind)
    except ValueError as e:
        raise ValueError(f"vessel file {vessel}: {e}") from None
    return factory(vessel)
