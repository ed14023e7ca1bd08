"""Typed, strict loading of YAML mappings into frozen dataclasses.

Every configuration file of the project (hardware config, simulator plant,
scenarios) goes through :func:`load_dataclass`. It rejects unknown keys, missing
keys and wrong types, then calls each object's ``check()`` hook for the rules
that types cannot express (``min < max``, positive rates). Every failure is one
:class:`~orion_daemon.core.errors.ConfigError` whose message names the file, the
dotted key, the bad value and what was expected::

    hwconfig/orion7p.yaml: tasks.command_rate_hz: got -5.0, expected a rate > 0 Hz

A ``check()`` hook reports a problem by raising :class:`Invalid` with the key
*relative to its own object*; the loader prefixes the path.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

import yaml

from orion_daemon.core.errors import ConfigError

T = TypeVar("T")


class Invalid(ValueError):
    """A value that has the right type but breaks a rule; raised by ``check()``."""

    def __init__(self, key: str, value: object, expected: str) -> None:
        super().__init__(f"{key}: got {value!r}, expected {expected}")
        self.key = key
        self.value = value
        self.expected = expected


def _join(path: str, key: str) -> str:
    if not path:
        return key
    if key.startswith("["):
        return f"{path}{key}"
    return f"{path}.{key}"


class _Loader:
    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, value: object, expected: str) -> ConfigError:
        shown = "<missing>" if value is _MISSING else repr(value)
        return ConfigError(f"{self.source}: {path or '<top>'}: got {shown}, expected {expected}")

    def convert(self, tp: Any, value: Any, path: str) -> Any:
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
        if tp is Any:
            return value
        if origin in (typing.Union, types.UnionType):
            if value is None and type(None) in args:
                return None
            non_none = [a for a in args if a is not type(None)]
            errors: list[ConfigError] = []
            for alt in non_none:
                try:
                    return self.convert(alt, value, path)
                except ConfigError as exc:
                    errors.append(exc)
            if len(errors) == 1:
                raise errors[0]
            raise self.fail(path, value, " or ".join(_describe(a) for a in args))
        if origin is typing.Literal:
            if value in args and not isinstance(value, bool):
                return value
            raise self.fail(path, value, "one of " + ", ".join(repr(a) for a in args))
        if dataclasses.is_dataclass(tp) and isinstance(tp, type):
            return self.dataclass(tp, value, path)
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            for member in tp:
                if value == member.value or (isinstance(value, str) and value == member.name):
                    return member
            raise self.fail(path, value, "one of " + ", ".join(repr(m.value) for m in tp))
        if tp is bool:
            if isinstance(value, bool):
                return value
            raise self.fail(path, value, "true or false")
        if tp is int:
            if isinstance(value, int) and not isinstance(value, bool):
                return value
            raise self.fail(path, value, "an integer")
        if tp is float:
            if isinstance(value, int | float) and not isinstance(value, bool):
                f = float(value)
                if math.isfinite(f):
                    return f
            raise self.fail(path, value, "a finite number")
        if tp is str:
            if isinstance(value, str):
                return value
            raise self.fail(path, value, "a string")
        if tp is Path:
            if isinstance(value, str) and value:
                return Path(value)
            raise self.fail(path, value, "a file path (string)")
        if origin is tuple:
            if not isinstance(value, list | tuple):
                raise self.fail(path, value, f"a list ({_describe(tp)})")
            if len(args) == 2 and args[1] is Ellipsis:
                return tuple(
                    self.convert(args[0], v, _join(path, f"[{i}]")) for i, v in enumerate(value)
                )
            if len(value) != len(args):
                raise self.fail(path, value, f"a list of {len(args)} items ({_describe(tp)})")
            return tuple(
                self.convert(a, v, _join(path, f"[{i}]"))
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        if origin is dict:
            if not isinstance(value, Mapping):
                raise self.fail(path, value, "a mapping")
            kt, vt = args
            return {
                self.convert(kt, k, path): self.convert(vt, v, _join(path, str(k)))
                for k, v in value.items()
            }
        raise TypeError(f"schema: unsupported field type {tp!r} at {path}")  # programming error

    def dataclass(self, cls: type[T], value: Any, path: str) -> T:
        if not isinstance(value, Mapping):
            raise self.fail(path, value, f"a mapping of {cls.__name__} fields")
        hints = typing.get_type_hints(cls)
        fields = {f.name: f for f in dataclasses.fields(cls) if f.init}  # type: ignore[arg-type]
        for key in value:
            if key not in fields:
                raise self.fail(
                    _join(path, str(key)),
                    value[key],
                    f"no such key (known keys: {', '.join(sorted(fields))})",
                )
        kwargs: dict[str, Any] = {}
        for name, field in fields.items():
            sub = _join(path, name)
            if name not in value:
                has_default = (
                    field.default is not dataclasses.MISSING
                    or field.default_factory is not dataclasses.MISSING
                )
                if has_default:
                    continue
                raise self.fail(sub, _MISSING, f"a value ({_describe(hints[name])})")
            kwargs[name] = self.convert(hints[name], value[name], sub)
        obj = cls(**kwargs)
        check = getattr(obj, "check", None)
        if callable(check):
            try:
                check()
            except Invalid as exc:
                shown = repr(exc.value)
                raise ConfigError(
                    f"{self.source}: {_join(path, exc.key)}: got {shown}, expected {exc.expected}"
                ) from None
        return obj


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING = _Missing()


def _describe(tp: Any) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is float:
        return "number"
    if tp is int:
        return "integer"
    if tp is str:
        return "string"
    if tp is bool:
        return "boolean"
    if tp is type(None):
        return "null"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_describe(args[0])}"
        return "list of " + ", ".join(_describe(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if isinstance(tp, type):
        return tp.__name__
    return str(tp)


def load_dataclass(cls: type[T], data: Any, source: str, path: str = "") -> T:
    """Build ``cls`` from an already-parsed mapping; ``source`` names the file in errors."""
    return _Loader(source).dataclass(cls, data, path)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; any I/O or syntax problem becomes a ConfigError naming the file."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from None


def load_yaml_file(cls: type[T], path: Path) -> T:
    """Read and validate one YAML file into ``cls``."""
    return load_dataclass(cls, read_yaml(path), str(path))


def check_range(key: str, value: float, low: float, high: float, unit: str = "") -> None:
    """Raise :class:`Invalid` unless ``low <= value <= high``."""
    if not low <= value <= high:
        raise Invalid(key, value, f"a value in [{low}, {high}]{(' ' + unit) if unit else ''}")


def check_positive(key: str, value: float, what: str = "a value > 0") -> None:
    """Raise :class:`Invalid` unless ``value > 0``."""
    if not value > 0:
        raise Invalid(key, value, what)
