"""Typed configuration: the one strict loader of config files, model metadata and flags
(:mod:`scan2cad_jrd.config.loader`). The built-in pipeline files and training presets are package
data of :mod:`scan2cad_jrd.presets`."""
from scan2cad_jrd.config.loader import config_from_mapping, config_to_json, convert_value, load_config, merge_tables, read_toml

__all__ = ["config_from_mapping", "config_to_json", "convert_value", "load_config", "merge_tables", "read_toml"]
