"""The one strict mapping of plain values (TOML tables, JSON metadata, command-line flags) onto the
project's frozen config dataclasses.

Rules (each an :class:`~scan2cad_jrd.errors.InputError` naming the source file and the key):

* unknown keys, at any level of nesting, are errors;
* every value is checked against its field's annotation: ``bool``, ``int`` (no bools, no floats),
  ``float`` (ints accepted and converted; finite only), ``str``, ``Path`` (from a string),
  ``Literal[...]``, ``Optional[...]`` / ``Union[...]``, ``Tuple[T, ...]``, ``Tuple[A, B]`` (exact
  length), bare ``tuple`` / ``list`` (a list of any values), ``Dict[K, V]``, ``numpy.ndarray``
  (nested lists of numbers, as float64; the dataclass checks the shape) and nested dataclasses (a table); TOML lists
  become tuples where the field is a tuple;
* a table for a nested dataclass overrides the field's *default value* (not the nested class's own
  defaults): ``[pretrain] steps = 600`` changes only ``steps`` of ``RecipeConfig().pretrain``;
* missing required fields and values the dataclass's ``__post_init__`` rejects are errors.

So a config file holds only the values that differ from the defaults.
"""
from __future__ import annotations

import collections.abc
import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Union

import numpy as np

from scan2cad_jrd.errors import InputError, PathLike

__all__ = ["config_from_mapping", "config_to_json", "convert_value", "load_config", "merge_tables", "read_toml"]

_NO_BASE = object()


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _bad(where: str, tp: Any, value: Any, source: Optional[PathLike]) -> InputError:
    return InputError(f"{where}: expected {_type_name(tp)}, got {type(value).__name__} {value!r}", source)


def _sequence(value: Any, where: str, source: Optional[PathLike]) -> list:
    if isinstance(value, (str, bytes, Mapping)) or not isinstance(value, (list, tuple)):
        raise InputError(f"{where}: expected a list, got {type(value).__name__} {value!r}", source)
    return list(value)


def convert_value(value: Any, tp: Any, where: str, source: Optional[PathLike], base: Any = _NO_BASE) -> Any:
    """``value`` checked against annotation ``tp`` (see the module docstring) and converted (list →
    tuple, int → float); ``where`` is the key named in errors.

    ``base``: the current value of the field (its default), which a table for a nested dataclass
    overrides.
    """
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        if len(options) == 1:  # Optional[X]: X's own, precise error
            return convert_value(value, options[0], where, source, base)
        for a in options:
            try:
                return convert_value(value, a, where, source, base)
            except InputError:
                continue
        raise _bad(where, tp, value, source)
    if origin is typing.Literal:
        if value in args and type(value) in {type(a) for a in args}:
            return value
        raise InputError(f"{where}: must be one of {list(args)}, got {value!r}", source)
    if origin in (tuple, list) or tp in (tuple, list):
        seq = _sequence(value, where, source)
        if origin is tuple and args and not (len(args) == 2 and args[1] is Ellipsis):
            if len(seq) != len(args):
                raise InputError(f"{where}: expected a list of {len(args)} values, got {len(seq)}", source)
            return tuple(convert_value(v, a, f"{where}[{i}]", source) for i, (v, a) in enumerate(zip(seq, args)))
        elem = args[0] if args else Any
        conv = [convert_value(v, elem, f"{where}[{i}]", source) for i, v in enumerate(seq)]
        return tuple(conv) if (origin or tp) is tuple else conv
    if origin in (dict, collections.abc.Mapping) or tp in (dict, collections.abc.Mapping):
        if not isinstance(value, Mapping):
            raise InputError(f"{where}: expected a table, got {type(value).__name__} {value!r}", source)
        kt, vt = args if len(args) == 2 else (Any, Any)
        return {convert_value(k, kt, f"{where} key", source): convert_value(v, vt, f"{where}.{k}", source)
                for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise InputError(f"{where}: expected a table of {tp.__name__} settings, got "
                             f"{type(value).__name__} {value!r}", source)
        return config_from_mapping(tp, value, source, where, base=base if isinstance(base, tp) else None)
    if tp is bool:
        if isinstance(value, bool):
            return value
    elif tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return int(value)
    elif tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if not math.isfinite(float(value)):
                raise InputError(f"{where}: must be finite, got {value!r}", source)
            return float(value)
    elif tp is str:
        if isinstance(value, str):
            return value
    elif tp is Path:
        if isinstance(value, (str, Path)):
            return Path(value)
    elif tp is np.ndarray:
        if isinstance(value, (list, tuple, np.ndarray)):
            try:
                return np.asarray(value, dtype=np.float64)
            except (TypeError, ValueError) as e:
                raise InputError(f"{where}: expected an array of numbers ({e})", source) from e
    elif isinstance(tp, type):
        if isinstance(value, tp):
            return value
    else:
        raise InputError(f"{where}: settings of type {_type_name(tp)} cannot be given as plain values", source)
    raise _bad(where, tp, value, source)


def _field_default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return _NO_BASE


def config_from_mapping(cls: type, values: Mapping[str, Any], source: Optional[PathLike] = None,
                        where: str = "", base: Any = None) -> Any:
    """Build the frozen dataclass ``cls`` from ``values`` strictly (see the module docstring).

    source : the file the values came from (or a label such as ``"command line"``), named in errors.
    where : the dotted key of ``values`` inside that source (``"stages.denoise"``), prefixed to keys.
    base : an instance of ``cls`` whose values fill the keys ``values`` leaves out (default: the
        field defaults).
    """
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise TypeError(f"{cls!r} is not a dataclass")
    if not isinstance(values, Mapping):
        raise InputError(f"{where or cls.__name__}: expected a table, got {type(values).__name__}", source)
    try:
        hints = typing.get_type_hints(cls)
    except NameError as e:  # a programming error: an annotation that does not resolve at runtime
        raise TypeError(f"annotations of {cls.__qualname__} do not resolve ({e})") from e
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{where}." if where else ""
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise InputError(f"unknown key '{prefix}{unknown[0]}' (known: {', '.join(sorted(fields)) or 'none'})", source)
    kwargs = {}
    for name, f in fields.items():
        current = getattr(base, name) if base is not None else _field_default(f)
        if name in values:
            kwargs[name] = convert_value(values[name], hints.get(name, Any), f"{prefix}{name}", source, current)
        elif base is not None:
            kwargs[name] = current
        elif current is _NO_BASE:
            raise InputError(f"missing required key '{prefix}{name}'", source)
    try:
        return cls(**kwargs)
    except InputError as e:
        raise InputError(f"{where or cls.__name__}: {e.reason}", source) from e
    except (TypeError, ValueError) as e:
        raise InputError(f"{where or cls.__name__}: {e}", source) from e


def config_to_json(config: Any) -> Dict[str, Any]:
    """A dataclass config as a JSON-able dict (tuples → lists, Paths → str), defaults included."""

    def plain(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, Mapping):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        return v

    return plain(config)


def read_toml(path: PathLike, what: str = "config file") -> Dict[str, Any]:
    """The parsed TOML file ``path``; InputError naming it when it is missing, unreadable or not TOML."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} does not exist", p)
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"not valid TOML ({e})", p) from e
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what} ({e})", p) from e


def merge_tables(base: Mapping[str, Any], overrides: Mapping[str, Any]) -> Dict[str, Any]:
    """``base`` with ``overrides`` applied; nested tables merge key by key, other values replace."""
    out = dict(base)
    for k, v in overrides.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), Mapping):
            out[k] = merge_tables(out[k], v)
        else:
            out[k] = v
    return out


def load_config(cls: type, path: PathLike, overrides: Optional[Mapping[str, Any]] = None,
                what: str = "config file") -> Any:
    """Read the TOML file ``path`` (its values override ``cls``'s defaults), apply ``overrides`` (a
    nested mapping, e.g. from command-line flags) on top, and build ``cls`` strictly."""
    data = merge_tables(read_toml(path, what), overrides or {})
    return config_from_mapping(cls, data, path)
