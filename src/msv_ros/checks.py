"""Finite checks of the values a node takes from a message or a solver."""

from __future__ import annotations

from typing import Any

import numpy as np

from msv_ros.convert import MessageError


def require_finite(name: str, value: Any, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float array, raising :class:`MessageError` if non-finite or of the wrong shape."""
    a = np.asarray(value, dtype=float)
    if shape is not None and a.shape != shape:
        raise MessageError(f"{name}: expected shape {shape}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise MessageError(f"{name}: non-finite value")
    return a


def is_finite(value: Any) -> bool:
    """True if every element of ``value`` is finite."""
    return bool(np.all(np.isfinite(np.asarray(value, dtype=float))))
