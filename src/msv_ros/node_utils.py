"""Former home of the node helpers, now one module each: :mod:`msv_ros.spin` (``run_node``, ``spin_lean``,
``LeanSpinner``, ``defer``), :mod:`msv_ros.graph` (``MatchReporter``, ``Subscribed``, ``PublisherGuard``),
:mod:`msv_ros.diagnostics` (``Diagnostics``, ``now_s``), :mod:`msv_ros.checks` (``require_finite``,
``is_finite``) and :mod:`msv_ros.params` (the dataclass parameter binding). Re-exported here until every import
site has moved."""

from __future__ import annotations

from msv_ros.checks import is_finite, require_finite
from msv_ros.diagnostics import Diagnostics, now_s
from msv_ros.graph import MATCH_TOPIC, SHARED_TOPICS, MatchReporter, PublisherGuard, Subscribed
from msv_ros.params import ParameterBinding, config_from_parameters, declare_dataclass_parameters
from msv_ros.spin import LeanSpinner, RCLError, defer, run_node, spin_lean, spin_until_shutdown

__all__ = [
    "MATCH_TOPIC",
    "RCLError",
    "SHARED_TOPICS",
    "Diagnostics",
    "LeanSpinner",
    "MatchReporter",
    "ParameterBinding",
    "PublisherGuard",
    "Subscribed",
    "config_from_parameters",
    "declare_dataclass_parameters",
    "defer",
    "is_finite",
    "now_s",
    "require_finite",
    "run_node",
    "spin_lean",
    "spin_until_shutdown",
]
