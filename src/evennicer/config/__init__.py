"""Layer 0: typed config dataclasses and the YAML loader. Imports no other layer."""

from .loader import config_from_dict, dump_yaml, load_config, resolve_config_path, to_dict
from .schema import (
    CameraConfig,
    Config,
    DataConfig,
    DecodersConfig,
    EvalConfig,
    EventCameraConfig,
    EventsConfig,
    GridConfig,
    MappingConfig,
    OutputConfig,
    RenderingConfig,
    SimulatorConfig,
    TrackingConfig,
)

__all__ = [
    "CameraConfig", "Config", "DataConfig", "DecodersConfig", "EvalConfig", "EventCameraConfig",
    "EventsConfig", "GridConfig", "MappingConfig", "OutputConfig", "RenderingConfig", "SimulatorConfig",
    "TrackingConfig", "config_from_dict", "dump_yaml", "load_config", "resolve_config_path", "to_dict",
]
