"""The one type checker of klane's configs: typed updates of frozen dataclasses by dotted key.

``--set train.lr=3e-4 model.backbone.depth=5``, config.json, a checkpoint's config and ``build(name, backbone=...)``
all go through ``set_fields``: each value is checked against the field's type hint (int -> float and list -> tuple
are the only conversions; a boolean field also takes the words true/false in any letter case), unknown keys are
errors listing the valid ones, and a dataclass's own ``__post_init__`` checks its values. A section (a nested
dataclass) is updated key by key from a dict, or replaced by an instance of one of its types. A dataclass with a
``named(name)`` classmethod (the model config) starts over from that name's defaults when its ``name`` changes.
"""

from __future__ import annotations

import ast
import dataclasses
import types
import typing
from collections.abc import Iterable, Mapping
from typing import Any

from klane.errors import ConfigKeyError, ConfigTypeError, InputError

_BOOL_WORDS = {"true": True, "false": False}  # a boolean field also takes these words in any letter case


def parse_value(text: str) -> Any:
    """A ``--set`` value: a Python literal (``ast.literal_eval``), else the bare word as a string."""
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError, MemoryError, RecursionError):
        return text  # bare words are strings: model.name=proj28-gfc-t3


def _type_name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")


def check_type(key: str, value: Any, hint: Any) -> Any:
    """``value`` checked against ``hint`` (int -> float, list -> tuple), or ConfigTypeError naming ``key``."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        for option in typing.get_args(hint):
            try:
                return check_type(key, value, option)
            except ConfigTypeError:
                continue
    elif hint is Any:
        return value
    elif hint is type(None) or hint is float or hint is int:
        if (checked := _check_scalar(value, hint)) is not _MISMATCH:
            return checked
    elif hint is bool and isinstance(value, str) and value.lower() in _BOOL_WORDS:
        return _BOOL_WORDS[value.lower()]  # --set train.tensorboard=true (a bare word, not the literal True)
    elif (checked := _check_container(key, value, hint, origin)) is not _MISMATCH:
        return checked
    raise ConfigTypeError(f"{key}: got {value!r} ({type(value).__name__}), expected {_type_name(hint)}")


_MISMATCH = object()  # what the helpers of check_type return for a value the hint does not take


def _check_scalar(value: Any, hint: Any) -> Any:
    """``value`` for the hint None, float (an int converted) or int, else _MISMATCH (a bool is no number)."""
    if hint is type(None):
        if value is None:
            return None
    elif hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
    elif hint is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    return _MISMATCH


def _check_container(key: str, value: Any, hint: Any, origin: Any) -> Any:
    """``value`` for the hint str, bool, dict, list, a dataclass, a tuple (from a list too; its items checked) or
    a dict/list generic, else _MISMATCH (a wrong tuple item raises ConfigTypeError naming it)."""
    if hint in (str, bool, dict, list) or (dataclasses.is_dataclass(hint) and isinstance(hint, type)):
        if isinstance(value, hint):
            return value
    elif origin is tuple or hint is tuple:
        if isinstance(value, (tuple, list)):
            return _check_tuple(key, tuple(value), typing.get_args(hint))
    elif origin in (dict, list) and isinstance(value, origin):
        return value
    return _MISMATCH


def _check_tuple(key: str, value: tuple, args: tuple) -> tuple:
    if not args:
        return value
    if len(args) == 2 and args[1] is Ellipsis:
        return tuple(check_type(f"{key}[{i}]", v, args[0]) for i, v in enumerate(value))
    if len(value) != len(args):
        raise ConfigTypeError(f"{key}: got {len(value)} values {value!r}, expected {len(args)}")
    return tuple(check_type(f"{key}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args)))


def _section_types(hint: Any) -> tuple[type, ...]:
    """The dataclass types a field may hold (one, or the members of a union of dataclasses)."""
    options = typing.get_args(hint) if typing.get_origin(hint) in (typing.Union, types.UnionType) else (hint,)
    return tuple(t for t in options if dataclasses.is_dataclass(t))


def _label(option: str, key: str) -> str:
    return f"{option} {key}" if option.startswith("--") else f"{option}: {key}"


def _set(obj: Any, parts: list[str], value: Any, option: str, done: str = "") -> Any:
    """A copy of ``obj`` with the field at ``parts`` set to ``value`` (typed); ``done`` is the dotted path of
    ``obj`` itself (for messages)."""
    head, rest = parts[0], parts[1:]
    key = _label(option, done + ".".join(parts))
    if isinstance(obj, dict):  # free-form dicts (data.source_args): any key, any literal
        return {**obj, head: _set(obj.get(head, {}), rest, value, option, f"{done}{head}.") if rest else value}
    if not dataclasses.is_dataclass(obj):
        raise ConfigKeyError(f"{key}: {type(obj).__name__} has no fields")
    names = [f.name for f in dataclasses.fields(obj)]
    if head not in names:
        raise ConfigKeyError(f"{key}: unknown key {head!r}; valid keys here: {names}")
    current = getattr(obj, head)
    if rest:
        return dataclasses.replace(obj, **{head: _set(current, rest, value, option, f"{done}{head}.")})
    hint = typing.get_type_hints(type(obj))[head]
    sections = _section_types(hint)
    if sections and not isinstance(value, sections):
        if not isinstance(value, Mapping):
            raise ConfigKeyError(f"{key}: {head!r} is a section; set one of its keys ({key}.<key>=...) or give a dict")
        return dataclasses.replace(obj, **{head: set_fields(current, value, option, prefix=f"{done}{head}.")})
    value = check_type(key, value, hint)
    if head == "name" and hasattr(type(obj), "named"):
        return obj if value == current else type(obj).named(value)  # the name picks the variant and its defaults
    return _replace(obj, head, value, key)


def _replace(obj: Any, name: str, value: Any, key: str) -> Any:
    try:
        return dataclasses.replace(obj, **{name: value})
    except (ValueError, TypeError) as exc:
        if isinstance(exc, (ConfigKeyError, ConfigTypeError, InputError)):
            raise
        raise InputError(f"{key}={value!r}: {exc}") from None


def set_fields(obj: Any, items: Iterable[str] | Mapping[str, Any], option: str = "--set", prefix: str = "") -> Any:
    """A copy of the dataclass ``obj`` with fields set by dotted key.

    Args:
        obj: a (frozen) dataclass instance.
        items: ``"key=value"`` strings (values parsed with ``parse_value``), or a mapping of dotted keys to values
            (used as given; a dict value updates a section key by key). ``name`` keys are applied first.
        option: how error messages name the source ("--set", a file name).
        prefix: the dotted path of ``obj`` itself, for messages.

    Raises:
        InputError (a ValueError): an item is not ``key=value``, or a value the dataclass refuses.
        ConfigKeyError (a KeyError): an unknown key (the message lists the valid ones).
        ConfigTypeError (a TypeError): a value of the wrong type.
    """
    pairs = []
    if isinstance(items, Mapping):
        upgrade = getattr(type(obj), "upgrade_dict", None)  # e.g. a klane 0.1 model config
        pairs = [(str(k), v) for k, v in (upgrade(items) if upgrade else items).items()]
    else:
        for item in items:
            if "=" not in item:
                raise InputError(f"{option} {item!r}: expected key=value, e.g. train.lr=3e-4")
            key, text = item.split("=", 1)
            pairs.append((key.strip(), parse_value(text.strip())))
    pairs.sort(key=lambda kv: kv[0].rsplit(".", 1)[-1] != "name")  # names first: a model name resets its section
    for key, value in pairs:
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise InputError(f"{option} {key!r}: empty key")
        obj = _set(obj, parts, value, option, prefix)
    return obj


def from_dict(cls: type, data: Any, where: str) -> Any:
    """Rebuild a dataclass from ``dataclasses.asdict`` output (config.json, a checkpoint's config): the defaults
    of ``cls`` with every key of ``data`` set (typed; unknown keys are ConfigKeyError naming ``where``)."""
    if not isinstance(data, Mapping):
        raise ConfigTypeError(f"{where}: expected a mapping of config keys, got {type(data).__name__}")
    return set_fields(cls(), data, option=where)
