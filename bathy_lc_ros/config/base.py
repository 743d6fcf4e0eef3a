"""Typed configuration machinery: dataclass sections with ranges, strict YAML load/dump, ROS-param flattening.

Every section is a frozen dataclass whose fields are declared with :func:`param` (default, range, help).
Unknown keys and out-of-range values raise :class:`ConfigError` naming the dotted key.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from pathlib import Path
from typing import Any, Mapping, TypeVar

import yaml

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration value or key is invalid; the message names the dotted key."""


def param(default: Any = dataclasses.MISSING, *, help: str = "", min: float | None = None,
          max: float | None = None, choices: tuple | None = None, factory: Any = None):
    """Declare a config field with its default, documentation and valid range."""
    meta = {"help": help, "min": min, "max": max, "choices": choices}
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _is_section(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _coerce(value: Any, tp: Any, key: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise ConfigError(f"{key}: expected an integer, got {value!r}")
        return int(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{key}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{key}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if _is_section(tp):
        return from_dict(tp, value, prefix=key)
    return value


def _check_range(value: Any, f: dataclasses.Field, key: str) -> None:
    lo, hi, choices = f.metadata.get("min"), f.metadata.get("max"), f.metadata.get("choices")
    vals = value if isinstance(value, tuple) else (value,)
    for v in vals:
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if not math.isfinite(v):
                raise ConfigError(f"{key}: {v} is not a finite number")
            if lo is not None and v < lo:
                raise ConfigError(f"{key}: {v} is below the minimum {lo}")
            if hi is not None and v > hi:
                raise ConfigError(f"{key}: {v} is above the maximum {hi}")
    if choices is not None and value not in choices:
        raise ConfigError(f"{key}: {value!r} is not one of {list(choices)}")


def _full_key(message: str, prefix: str) -> str:
    """``message`` from a section's ``check()``, its leading key made a full dotted path under ``prefix``.

    The message may name the key relative to the section (``iou_min: ...``) or starting with the section's
    own name (``candidates.search_radius_max_m ...``); either way the section path is not repeated.
    """
    own = prefix.rstrip(".").rpartition(".")[2] + "."
    return (prefix[:-len(own)] if message.startswith(own) else prefix) + message


def validate(cfg: Any, prefix: str = "") -> None:
    """Check every field of a section (recursively) against its declared range, then its ``check()``.

    Raises ConfigError naming the full dotted key; ``prefix`` is the section's own path (``"detection."``).
    """
    hints = typing.get_type_hints(type(cfg))
    for f in dataclasses.fields(cfg):
        key = f"{prefix}{f.name}"
        value = getattr(cfg, f.name)
        if _is_section(hints[f.name]):
            validate(value, prefix=key + ".")
        else:
            _check_range(value, f, key)
    post = getattr(cfg, "check", None)
    if callable(post):
        try:
            post()
        except ConfigError as exc:
            if not prefix:
                raise
            raise ConfigError(_full_key(str(exc), prefix)) from None


def from_dict(cls: type[T], data: Mapping[str, Any] | None, prefix: str = "") -> T:
    """Build section ``cls`` from a (nested) mapping; unknown keys and bad values raise ConfigError."""
    data = {} if data is None else data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{prefix or '<root>'}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(names))
    if unknown:
        dotted = ", ".join(f"{prefix}.{k}" if prefix else str(k) for k in unknown)
        raise ConfigError(f"unknown config key(s): {dotted}")
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(value, hints[name], key)
    cfg = cls(**kwargs)
    validate(cfg, prefix=f"{prefix}." if prefix else "")
    return cfg


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested plain-Python dict (tuples become lists) suitable for YAML/JSON."""
    out = {}
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            v = to_dict(v)
        elif isinstance(v, tuple):
            v = list(v)
        out[f.name] = v
    return out


def read_yaml(path: str | Path) -> dict[str, Any]:
    """The mapping in a YAML file; ConfigError if missing, invalid, or not a mapping."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file not found: {path}")
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {path} is not valid YAML: {' '.join(str(exc).split())}") from None
    if not isinstance(data, Mapping):
        raise ConfigError(f"config file {path}: expected a mapping at the top level, got {type(data).__name__}")
    return dict(data)


def load_yaml(cls: type[T], path: str | Path | None) -> T:
    """Load section ``cls`` from a YAML file (None → defaults)."""
    return from_dict(cls, {} if path is None else read_yaml(path))


def dump_yaml(cfg: Any, path: str | Path) -> Path:
    """Write ``cfg`` as YAML (the config a run used, written next to its results)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(to_dict(cfg), sort_keys=False))
    return path


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """Dotted-key view for ROS parameters: ``{'detector.min_matches': 3, ...}``."""
    out: dict[str, Any] = {}
    for k, v in to_dict(cfg).items():
        _flatten_into(out, f"{prefix}{k}", v)
    return out


def _flatten_into(out: dict, key: str, v: Any) -> None:
    if isinstance(v, dict):
        for k2, v2 in v.items():
            _flatten_into(out, f"{key}.{k2}", v2)
    else:
        out[key] = v


def unflatten(flat: Mapping[str, Any]) -> dict[str, Any]:
    """Inverse of :func:`flatten`."""
    out: dict[str, Any] = {}
    for key, v in flat.items():
        node = out
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = v
    return out


def describe(cls: type) -> dict[str, str]:
    """Dotted key -> help text (for ROS parameter descriptors and docs)."""
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if _is_section(hints[f.name]):
            out.update({f"{f.name}.{k}": v for k, v in describe(hints[f.name]).items()})
        else:
            out[f.name] = f.metadata.get("help", "")
    return out
