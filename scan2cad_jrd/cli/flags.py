"""Command-line options that set config fields, built into the configs by the strict loader.

A command lists the options that set fields of its config as ``{option: "field.sub_field"}`` (the
option's parameter name, as click reports it); :func:`config_from_flags` nests the values and builds
the config with :func:`scan2cad_jrd.config.loader.config_from_mapping`, so flags get the same type
checks and error messages as config files. ``tests/test_cli_flags.py`` checks that every option of
every command maps onto a config field (or a library parameter) with the same default.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional

from scan2cad_jrd.config.loader import config_from_mapping, merge_tables

SOURCE = "command line"


def nest(fields: Mapping[str, str], params: Mapping[str, Any]) -> dict:
    """``{"a.b": "x"}`` and ``{"x": 1}`` → ``{"a": {"b": 1}}``: option values as a nested table."""
    out: dict = {}
    for option, path in fields.items():
        *head, last = path.split(".")
        table = out
        for key in head:
            table = table.setdefault(key, {})
        table[last] = params[option]
    return out


def config_from_flags(cls: type, fields: Mapping[str, str], params: Mapping[str, Any],
                      extra: Optional[Mapping[str, Any]] = None) -> Any:
    """``cls`` from the options named in ``fields`` (values from ``params``, e.g. ``ctx.params``)
    plus ``extra`` (a nested table of values the command computes itself)."""
    return config_from_mapping(cls, merge_tables(nest(fields, params), extra or {}), SOURCE)
