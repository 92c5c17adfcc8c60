"""Plain data (YAML, JSON, checkpoint dicts) <-> the frozen config dataclasses of model/ and training/.

Every config of the network, the training and the synthetic generator is a frozen dataclass that checks
itself in `__post_init__`; this one converter builds them from nested mappings by their type hints and turns
them back into plain data, so each room reads its configs the same way. A key no field knows raises
`ConfigError` naming its dotted path, so a typo never passes silently with a default. What it understands:
nested dataclasses (a dataclass with an `enabled` field may also be given as just `true` / `false`), tuples
(`tuple[X, ...]` and fixed length; a lone scalar is a one-item tuple), `X | None`, other unions (the first
member that takes the value), `Literal`, `Enum`, `bool` (only true / false), `int`, `float` and `str`
(numbers also from their text, as YAML leaves `1e-4` a string). Torch-free: model/ and training/ both
import it, and model/ must not import training/.
"""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from model.errors import ConfigError

T = TypeVar("T")
# A custom reader for one config type: (value, dotted key path) -> the config. The training config builds
# its `model` section from a preset name this way.
Builder = Callable[[Any, str], Any]


def from_mapping(
    cls: type[T], data: Any, *, builders: Mapping[type, Builder] | None = None, path: str = ""
) -> T:
    """Build the dataclass `cls` from a mapping; `path` is the dotted key of `data` in a larger tree (for
    the messages). Values that already are config objects are kept as they are."""
    return _build(cls, data, path, builders or {})


def to_mapping(config: Any) -> dict[str, Any]:
    """A config as plain data for JSON and YAML: nested configs as dicts, tuples as lists, enums as values."""
    return {f.name: _plain(getattr(config, f.name)) for f in dataclasses.fields(config)}


def deep_merge(base: Mapping[str, Any], changes: Mapping[str, Any]) -> dict[str, Any]:
    """`base` with `changes` applied; where both hold a mapping under one key, they merge key by key."""
    merged = dict(base)
    for key, value in changes.items():
        old = merged.get(key)
        both = isinstance(value, Mapping) and isinstance(old, Mapping)
        merged[key] = deep_merge(old, value) if both else value
    return merged


def _build(cls: type, data: Any, path: str, builders: Mapping[type, Builder]) -> Any:
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    unknown = sorted(str(key) for key in data if key not in fields)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} key(s): {', '.join(prefix + key for key in unknown)}")
    kwargs = {name: _convert(hints[name], value, prefix + name, builders) for name, value in data.items()}
    try:
        return cls(**kwargs)
    except ConfigError as err:  # a __post_init__ check: say where in the tree it failed
        raise ConfigError(f"{path}: {err}" if path else str(err)) from None
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{path or cls.__name__}: {err}") from None


def _convert(kind: Any, value: Any, path: str, builders: Mapping[type, Builder]) -> Any:
    if kind in builders:
        return builders[kind](value, path)
    if kind is Any:
        return value
    if dataclasses.is_dataclass(kind):
        if isinstance(value, bool) and "enabled" in {f.name for f in dataclasses.fields(kind)}:
            return _build(kind, {"enabled": value}, path, builders)
        return _build(kind, value, path, builders)
    origin, args = typing.get_origin(kind), typing.get_args(kind)
    if origin is tuple:
        return _tuple(args, value, path, builders)
    if origin in (typing.Union, types.UnionType):
        return _union(args, value, path, builders)
    if origin is typing.Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{path}: {value!r} is not one of {choices}")
        return value
    if isinstance(kind, type) and issubclass(kind, enum.Enum):
        try:
            return kind(value)
        except ValueError:
            choices = ", ".join(repr(member.value) for member in kind)
            raise ConfigError(f"{path}: {value!r} is not one of {choices}") from None
    if kind in (bool, int, float, str):
        return _scalar(kind, value, path)
    if isinstance(kind, type) and isinstance(value, kind):
        return value
    raise ConfigError(f"{path}: {value!r} is not a valid {getattr(kind, '__name__', kind)}")


def _tuple(args: tuple, value: Any, path: str, builders: Mapping[type, Builder]) -> tuple:
    items = list(value) if isinstance(value, list | tuple) else [value]
    if not args or (len(args) == 2 and args[1] is Ellipsis):
        item_kind = args[0] if args else Any
        return tuple(_convert(item_kind, item, path, builders) for item in items)
    if len(items) != len(args):
        raise ConfigError(f"{path}: expected {len(args)} values, got {len(items)}")
    return tuple(_convert(k, item, path, builders) for k, item in zip(args, items, strict=True))


def _union(args: tuple, value: Any, path: str, builders: Mapping[type, Builder]) -> Any:
    if value is None and type(None) in args:
        return None
    errors = []
    for member in (a for a in args if a is not type(None)):
        try:
            return _convert(member, value, path, builders)
        except ConfigError as err:
            errors.append(str(err))
    raise ConfigError(errors[0] if len(errors) == 1 else f"{path}: {value!r} fits none of its types")


def _scalar(kind: type, value: Any, path: str) -> Any:
    if kind is bool:
        if isinstance(value, bool):
            return value
    elif kind is str:
        if isinstance(value, str):
            return value
        if isinstance(value, int | float) and not isinstance(value, bool):
            return str(value)
    elif not isinstance(value, bool):
        try:
            if kind is float and isinstance(value, int | float | str):
                return float(value)
            if kind is int and isinstance(value, int):
                return value
            if kind is int and isinstance(value, float) and value.is_integer():
                return int(value)
            if kind is int and isinstance(value, str):
                return int(value)
        except ValueError:
            pass
    raise ConfigError(f"{path}: {value!r} is not a valid {kind.__name__}")


def _plain(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return to_mapping(value)
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    return value
