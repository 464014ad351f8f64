"""ROS parameters declared from dataclasses: one parameter per (nested) field, checked, described, and
resolvable without ROS (the launcher validates a run's configuration with the same code before it starts).

A field may carry metadata (all optional; :func:`meta` builds it)::

    @dataclass
    class SimNodeConfig:
        dt: float = field(default=0.01, metadata=meta("integration step [s]", range=(1e-4, 1.0)))

- ``description``: the text of ``ros2 param describe``; without it the description comes from the class
  docstring's ``Attributes`` section (``name : text``) or the field's comment (on its line or the lines just
  above it), base classes included.
- ``range``: ``(low, high)`` (inclusive; ``math.inf`` for an open end): a ``FloatingPointRange`` /
  ``IntegerRange`` of the descriptor for scalars, and a check of every element for lists.
- ``fixed``: the reason the value cannot change while the node runs (the node builds its core from it once):
  ``ros2 param set`` is refused with that reason, and ``ros2 param describe`` shows it in the description and
  the constraints. (Not rclpy's ``read_only`` flag: rclpy refuses those before any callback, with a reason that
  does not say why.)

:func:`declare_dataclass_parameters` also takes ``fixed=`` for the whole set or by name (the node knows what it
builds once). :func:`resolve_parameters` is what the node's declaration does, without a node: the values after
defaults and given parameters, with every error found (one per parameter, then the set's validation).
"""

from __future__ import annotations

import ast
import dataclasses
import enum
import inspect
import io
import math
import re
import sys
import textwrap
import tokenize
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from typing import Any, TypeVar

T = TypeVar("T")

_SCALARS = (bool, int, float, str)

#: parameters every rclpy node has besides the ones it declares
ROS_BUILTIN_PARAMETERS = ("use_sim_time", "start_type_description_service")


def meta(description: str | None = None, *, range: tuple[float, float] | None = None,
         fixed: str | None = None) -> dict[str, Any]:
    """Field metadata for a parameter: ``field(default=..., metadata=meta("what [unit]", range=(0, inf)))``."""
    out: dict[str, Any] = {}
    if description is not None:
        out["description"] = description
    if range is not None:
        out["range"] = (float(range[0]), float(range[1]))
    if fixed is not None:
        out["fixed"] = fixed
    return out


class ParameterBinding(typing.Generic[T]):
    """Parameters declared from a dataclass; ``config`` is a new dataclass instance after each accepted set."""

    def __init__(self, config: T):
        self.config = config


@dataclasses.dataclass(frozen=True)
class ParameterSet:
    """One :func:`declare_dataclass_parameters` call of a node, for :func:`resolve_parameters`."""

    defaults: Any
    validate: Callable[[Any], None] | None = None
    prefix: str = ""


@dataclasses.dataclass(frozen=True)
class Leaf:
    """One parameter of a dataclass: its dotted name, kind ('scalar' | 'list' | 'enum'), element type,
    default, description, range and the reason it is fixed ('' if it may change while running)."""

    name: str
    kind: str
    tp: Any
    default: Any
    description: str = ""
    range: tuple[float, float] | None = None
    fixed: str = ""


# --------------------------------------------------------------------------------------- field types


def _field_kind(tp: Any) -> tuple[str, Any]:
    """('scalar', type) | ('list', elem type) | ('enum', Enum class) | ('dataclass', class)."""
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        elem = args[0] if args else float
        if elem not in _SCALARS:
            raise TypeError(f"list parameters must hold bool/int/float/str, got {elem}")
        return "list", elem
    if origin in (typing.Union, types.UnionType):
        raise TypeError(f"optional/union parameter types are not supported: {tp}")
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return "enum", tp
    if dataclasses.is_dataclass(tp):
        return "dataclass", tp
    if tp in _SCALARS:
        return "scalar", tp
    raise TypeError(f"unsupported parameter type {tp}")


def leaves(cfg: Any, prefix: str = "") -> list[Leaf]:
    """Every parameter of a dataclass instance (nested dataclasses flattened to dotted names)."""
    hints = typing.get_type_hints(type(cfg))
    docs = field_docs(type(cfg))
    out = []
    for f in dataclasses.fields(cfg):
        kind, tp = _field_kind(hints[f.name])
        value = getattr(cfg, f.name)
        name = f"{prefix}{f.name}"
        if kind == "dataclass":
            out.extend(leaves(value, name + "."))
            continue
        rng = f.metadata.get("range")
        out.append(Leaf(name, kind, tp, value, docs.get(f.name, ""),
                        None if rng is None else (float(rng[0]), float(rng[1])), str(f.metadata.get("fixed", ""))))
    return out


def _to_param_value(kind: str, tp: Any, value: Any) -> Any:
    if kind == "enum":
        return value.name
    if kind == "list":
        if tp is float:
            return [float(v) for v in value]
        return list(value)
    if tp is float:
        return float(value)
    return value


def _from_param_value(name: str, kind: str, tp: Any, value: Any) -> Any:
    """Convert a parameter value to the field's type; ValueError with a clear message if impossible."""
    if kind == "enum":
        # by member name, case-insensitively, or by member value (``LOCKSTEP``, ``lockstep``)
        text = str(value)
        for member in tp:
            if text.upper() == member.name.upper() or text == str(member.value):
                return member
        raise ValueError(f"{name}: {value!r} is not one of {[m.name for m in tp]}")
    if kind == "list":
        if isinstance(value, str | bytes | int | float | bool):
            raise ValueError(f"{name}: expected a list, got {value!r}")
        seq = list(value) if value is not None else []
        if tp is float:
            if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in seq):
                raise ValueError(f"{name}: expected a list of numbers, got {value!r}")
            vals = [float(v) for v in seq]
            if not all(math.isfinite(v) for v in vals):
                raise ValueError(f"{name}: non-finite value in {vals}")
            return vals
        if not all(isinstance(v, tp) and not (tp is int and isinstance(v, bool)) for v in seq):
            raise ValueError(f"{name}: expected a list of {tp.__name__}, got {value!r}")
        return seq
    if tp is float:
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise ValueError(f"{name}: expected a number, got {value!r}")
        if not math.isfinite(float(value)):
            raise ValueError(f"{name}: non-finite value {value}")
        return float(value)
    if tp is int and (not isinstance(value, int) or isinstance(value, bool)):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if tp is bool and not isinstance(value, bool):
        raise ValueError(f"{name}: expected true/false, got {value!r}")
    if tp is str and not isinstance(value, str):
        raise ValueError(f"{name}: expected a string, got {value!r}")
    return value


def _check_range(leaf: Leaf, full: str, value: Any) -> None:
    if leaf.range is None or leaf.kind == "enum" or leaf.tp not in (int, float):
        return
    lo, hi = leaf.range
    for v in (value if leaf.kind == "list" else [value]):
        if not lo <= v <= hi:
            raise ValueError(f"{full}: {v!r} is outside [{_fmt(lo)}, {_fmt(hi)}]")


def _fmt(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


def _convert(leaf: Leaf, full: str, value: Any) -> Any:
    v = _from_param_value(full, leaf.kind, leaf.tp, value)
    _check_range(leaf, full, v)
    return v


def _rebuild(cfg: Any, values: dict[str, Any], prefix: str = "") -> Any:
    hints = typing.get_type_hints(type(cfg))
    changes = {}
    for f in dataclasses.fields(cfg):
        name = f"{prefix}{f.name}"
        kind, tp = _field_kind(hints[f.name])
        if kind == "dataclass":
            changes[f.name] = _rebuild(getattr(cfg, f.name), values, name + ".")
        elif name in values:
            v = values[name]
            if typing.get_origin(hints[f.name]) is tuple:
                v = tuple(v)
            changes[f.name] = v
    return dataclasses.replace(cfg, **changes)


# -------------------------------------------------------------------------------------- descriptions


def field_docs(cls: type) -> dict[str, str]:
    """Description of each field of a dataclass: its ``description`` metadata, else its entry in the class
    docstring's ``Attributes`` section, else its comment (base classes first, the subclass wins)."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        docs.update(_comment_docs(klass))
        docs.update(_attribute_docs(klass.__dict__.get("__doc__") or ""))
    for f in dataclasses.fields(cls):
        if f.metadata.get("description"):
            docs[f.name] = str(f.metadata["description"])
    return docs


_TYPE_LIKE = re.compile(r"^[\w\[\], .|]+$")


def _attribute_docs(doc: str) -> dict[str, str]:
    """``name : text`` entries of a numpy-style ``Attributes`` section (``a, b : text`` for several; a type
    after the colon is dropped when an indented description follows)."""
    lines = inspect.cleandoc(doc).splitlines()
    out: dict[str, str] = {}
    try:
        start = next(i for i in range(len(lines) - 1)
                     if lines[i].strip() == "Attributes" and set(lines[i + 1].strip()) == {"-"})
    except StopIteration:
        return out
    names: list[str] = []
    head, body = "", list[str]()

    def flush() -> None:
        parts = [p for p in ([head] if head and not (body and _TYPE_LIKE.match(head) and len(head) < 32) else [])]
        text = " ".join([*parts, *body]).strip()
        for n in names:
            if text:
                out[n] = text

    for line in lines[start + 2:]:
        if not line.strip():
            continue
        if not line.startswith((" ", "\t")):
            m = re.match(r"^([\w, ]+?)\s*:\s*(.*)$", line)
            if m is None:
                break  # the next section
            flush()
            names = [n.strip() for n in m.group(1).split(",") if n.strip()]
            head, body = m.group(2).strip(), []
        else:
            body.append(line.strip())
    flush()
    return out


def _comment_docs(cls: type) -> dict[str, str]:
    """The comment of each annotated field in the class body: on its line, else the comment lines just above."""
    try:
        src = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):
        return {}
    comments: dict[int, str] = {}
    try:
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            if tok.type == tokenize.COMMENT:
                comments[tok.start[0]] = tok.string.lstrip("#").strip()
        tree = ast.parse(src)
    except (SyntaxError, tokenize.TokenError):
        return {}
    lines = src.splitlines()
    out: dict[str, str] = {}
    node = tree.body[0] if tree.body else None
    if not isinstance(node, ast.ClassDef):
        return out
    group, last_end = "", -1  # a comment block above a field also describes the fields right below it
    for stmt in node.body:
        if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
            group = ""
            continue
        end = stmt.end_lineno or stmt.lineno
        text = next((comments[n] for n in range(stmt.lineno, end + 1) if n in comments), "")
        above: list[str] = []
        n = stmt.lineno - 1
        while n >= 1 and lines[n - 1].strip().startswith("#"):
            above.insert(0, comments.get(n, ""))
            n -= 1
        if above:
            group = " ".join(a for a in above if a)
        elif stmt.lineno != last_end + 1:
            group = ""  # a blank line or other code ends the group
        last_end = end
        if text and group and above:
            text = f"{text} ({group})"
        text = text or group
        if text:
            out[stmt.target.id] = text
    return out


# -------------------------------------------------------------------------------------- resolve


def parameter_names(sets: Sequence[ParameterSet]) -> list[str]:
    """Every parameter name the sets declare (with their prefixes)."""
    return [f"{s.prefix}{leaf.name}" for s in sets for leaf in leaves(s.defaults)]


@dataclasses.dataclass
class Resolved:
    """What :func:`resolve_parameters` found: the configs (one per set, None where an error stopped it), every
    parameter's value in ROS form, and the errors as ``(parameter, rule)``."""

    configs: list[Any]
    values: dict[str, Any]
    errors: list[tuple[str, str]]


def resolve_parameters(sets: Sequence[ParameterSet], given: Mapping[str, Any]) -> Resolved:
    """The configs a node declaring ``sets`` would hold with the parameter values ``given`` (unknown names are
    ignored here; the caller reports them). Every conversion or range error is reported, then each set's
    ``validate`` (its first error) where its values converted."""
    configs: list[Any] = []
    values: dict[str, Any] = {}
    errors: list[tuple[str, str]] = []
    for s in sets:
        converted: dict[str, Any] = {}
        bad = False
        for leaf in leaves(s.defaults):
            full = f"{s.prefix}{leaf.name}"
            if full in given:
                try:
                    converted[leaf.name] = _convert(leaf, full, given[full])
                except ValueError as e:
                    errors.append((full, _rule(str(e), full)))
                    bad = True
        if bad:
            configs.append(None)
            continue
        try:
            config = _rebuild(s.defaults, converted)
            if s.validate is not None:
                s.validate(config)
        except (ValueError, TypeError) as e:
            errors.append((_named_parameter(str(e), s, given), _rule(str(e), "")))
            configs.append(None)
            continue
        configs.append(config)
        for leaf in leaves(config):
            values[f"{s.prefix}{leaf.name}"] = _to_param_value(leaf.kind, leaf.tp, leaf.default)
    return Resolved(configs, values, errors)


def _rule(message: str, name: str) -> str:
    return message[len(name) + 1:].strip() if name and message.startswith(name + ":") else message


def _named_parameter(message: str, s: ParameterSet, given: Mapping[str, Any]) -> str:
    """The parameter a validation message is about: a declared name it mentions, preferring given ones (''
    if none)."""
    found = {n: m.start() for n in (leaf.name for leaf in leaves(s.defaults))
             if (m := re.search(rf"(?<![\w.]){re.escape(n)}(?![\w])", message))}
    mentioned = sorted(found, key=found.__getitem__)  # in the order the message names them
    given_ones = [n for n in mentioned if f"{s.prefix}{n}" in given]
    pick = (given_ones or mentioned or [""])[0]
    return f"{s.prefix}{pick}" if pick else ""


def config_from_parameters(defaults: T, params: dict[str, Any], validate: Callable[[T], None] | None = None) -> T:
    """The dataclass a node would hold after declaring ``defaults`` with the parameter values ``params``.

    For tools that build a node's core without ROS (the in-process runner): ``params`` is the
    ``ros__parameters`` mapping of a scenario file (dotted names for nested fields); unknown keys are ignored,
    values are checked exactly as :func:`declare_dataclass_parameters` checks them (the first error raised).
    """
    specs = {leaf.name: leaf for leaf in leaves(defaults)}
    values = {name: _convert(specs[name], name, value) for name, value in params.items() if name in specs}
    config = _rebuild(defaults, values)
    if validate is not None:
        validate(config)
    return config


# -------------------------------------------------------------------------------------------- declare


def descriptor_of(leaf: Leaf, full: str, fixed: str = "") -> Any:
    """The ``ParameterDescriptor`` of a parameter: description (with the reason it is fixed), constraints,
    type-dependent dynamic typing (float fields take integers) and numeric range."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    text = leaf.description or full
    constraints = []
    if leaf.kind == "enum":
        constraints.append(f"one of {', '.join(m.name for m in leaf.tp)}")
    if leaf.range is not None and leaf.tp in (int, float):
        constraints.append(f"{'each value ' if leaf.kind == 'list' else ''}in [{_fmt(leaf.range[0])}, "
                           f"{_fmt(leaf.range[1])}]")
    if fixed:
        text += f" [fixed while running: {fixed}]"
        constraints.append("fixed while the node runs (set it at start)")
    d = ParameterDescriptor(
        name=full, description=text, additional_constraints="; ".join(constraints),
        dynamic_typing=(leaf.tp is float and leaf.kind in ("scalar", "list")),
    )
    if leaf.range is not None and leaf.kind == "scalar":
        lo, hi = (max(-sys.float_info.max, min(v, sys.float_info.max)) for v in leaf.range)
        if leaf.tp is float:
            d.floating_point_range = [FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]
        elif leaf.tp is int:
            big = 2**63 - 1
            d.integer_range = [IntegerRange(from_value=int(max(lo, -big)), to_value=int(min(hi, big)), step=0)]
    return d


def declare_dataclass_parameters(
    node: Any,
    defaults: T,
    validate: Callable[[T], None] | None = None,
    prefix: str = "",
    fixed: bool | str | Mapping[str, str] | Sequence[str] = False,
) -> ParameterBinding[T]:
    """Declare one ROS parameter per (nested) dataclass field, with the dataclass defaults.

    Nested dataclasses give dotted names (``wind.speed``); enums are declared as their member name; float
    fields accept integers from YAML (``final_time: 35``). The parameter files/overrides given to the node
    are read at declaration and must pass the type checks, ranges and ``validate`` (called with the new
    dataclass, raising ``ValueError`` to reject), else the node fails to start with the message. Later
    ``set_parameters`` calls are validated the same way and rejected with the reason.

    Every parameter gets a ``ParameterDescriptor`` (:func:`descriptor_of`). ``fixed`` names the parameters the
    node uses only at start (their changes are refused with the reason): True or a reason for all, a sequence of
    names (field names, without ``prefix``), or ``{name: reason}``; a field's ``fixed`` metadata also fixes it.

    Returns
    -------
    ParameterBinding
        ``binding.config`` is the dataclass of the current, validated values.
    """
    from rcl_interfaces.msg import SetParametersResult

    all_leaves = leaves(defaults)
    specs = {f"{prefix}{leaf.name}": leaf for leaf in all_leaves}
    values: dict[str, Any] = {}
    fixed_reasons: dict[str, str] = {}
    for leaf in all_leaves:
        full = f"{prefix}{leaf.name}"
        reason = fixed_reasons[full] = _fixed_reason(fixed, leaf)
        param = node.declare_parameter(full, _to_param_value(leaf.kind, leaf.tp, leaf.default),
                                       descriptor_of(leaf, full, reason))
        values[leaf.name] = _convert(leaf, full, param.value)
    config = _rebuild(defaults, values)
    if validate is not None:
        validate(config)
    binding: ParameterBinding[T] = ParameterBinding(config)

    def on_set(params: list[Any]) -> Any:
        new_values: dict[str, Any] = {}
        try:
            for p in params:
                leaf = specs.get(p.name)
                if leaf is None:
                    continue
                if fixed_reasons[p.name]:
                    return SetParametersResult(successful=False, reason=(
                        f"{p.name} is fixed while the node runs ({fixed_reasons[p.name]}); restart the node with "
                        f"the new value"))
                new_values[leaf.name] = _convert(leaf, p.name, p.value)
            if not new_values:
                return SetParametersResult(successful=True)
            candidate = _rebuild(binding.config, new_values)
            if validate is not None:
                validate(candidate)
        except ValueError as e:
            return SetParametersResult(successful=False, reason=str(e))
        binding.config = candidate
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return binding


def _fixed_reason(fixed: bool | str | Mapping[str, str] | Sequence[str], leaf: Leaf) -> str:
    if leaf.fixed:
        return leaf.fixed
    default = "used only at start; restart the node to change it"
    if fixed is True:
        return default
    if isinstance(fixed, str):
        return fixed
    if isinstance(fixed, Mapping):
        return str(fixed.get(leaf.name, ""))
    if fixed and leaf.name in fixed:
        return default
    return ""


__all__ = [
    "Leaf",
    "ParameterBinding",
    "ParameterSet",
    "ROS_BUILTIN_PARAMETERS",
    "Resolved",
    "config_from_parameters",
    "declare_dataclass_parameters",
    "descriptor_of",
    "field_docs",
    "leaves",
    "meta",
    "parameter_names",
    "resolve_parameters",
]
