"""Configuration: frozen dataclasses loaded from YAML with full validation.

Every field declares its unit, allowed range or choices (:mod:`.schema`); the loader walks the
dataclasses, collects *all* problems (unknown key, wrong type, NaN, out of range, bad choice)
and raises one :class:`~trms_rt.errors.ConfigError` naming each key, the value and what is
allowed (:mod:`.validate`). Files are read by a hardened YAML loader, one or several layered
ones (:mod:`.loading`); :mod:`.render` turns a config back into data and into the commented
template. ``trms-rt check-config`` prints the problems.
"""

from trms_rt.config.loading import (
    MAX_CONFIG_BYTES,
    MAX_YAML_DEPTH,
    ConfigPaths,
    config_errors,
    load_config,
    load_config_mapping,
    parse_config_text,
    parse_yaml_mapping,
)
from trms_rt.config.render import as_mapping, json_str, render_yaml, with_settings
from trms_rt.config.schema import (
    MAX_LENGTH_M,
    MAX_MASS_KG,
    ActuatorConfig,
    BusConfig,
    Config,
    ControlConfig,
    EmulatorConfig,
    EstimatorConfig,
    FaultConfig,
    FmuConfig,
    HomeConfig,
    IlcConfig,
    LogConfig,
    LoopConfig,
    NodeCheckConfig,
    Pair,
    PlantConfig,
    ReferenceConfig,
    RotorConfig,
    SensingConfig,
    ServiceConfig,
    SettlePlanConfig,
    StepBound,
    StructureConfig,
    TrialConfig,
    spec,
)
from trms_rt.config.validate import MAX_TRIAL_MEMORY_BYTES, trial_memory_bytes, validate

__all__ = [
    "ConfigPaths",
    "load_config_mapping",
    "parse_yaml_mapping",
    "ActuatorConfig",
    "BusConfig",
    "Config",
    "ControlConfig",
    "EmulatorConfig",
    "EstimatorConfig",
    "FaultConfig",
    "HomeConfig",
    "IlcConfig",
    "LogConfig",
    "LoopConfig",
    "MAX_CONFIG_BYTES",
    "MAX_LENGTH_M",
    "MAX_MASS_KG",
    "MAX_TRIAL_MEMORY_BYTES",
    "MAX_YAML_DEPTH",
    "NodeCheckConfig",
    "Pair",
    "PlantConfig",
    "ReferenceConfig",
    "RotorConfig",
    "SensingConfig",
    "ServiceConfig",
    "SettlePlanConfig",
    "StepBound",
    "StructureConfig",
    "FmuConfig",
    "TrialConfig",
    "as_mapping",
    "config_errors",
    "json_str",
    "load_config",
    "parse_config_text",
    "render_yaml",
    "spec",
    "trial_memory_bytes",
    "validate",
    "with_settings",
]
