"""Configuration: frozen dataclasses loaded from TOML files in ``configs/``.

A config file is a TOML document whose tables mirror :class:`SweepConfig`; any value can be
overridden on the command line with dotted ``key=value`` arguments
(``design.max_actuators=1 score.alpha=0.5``). Unknown keys are rejected with the nearest valid
name; values are checked for type and range, and every error names the key.
:mod:`.schema` holds the tables, :mod:`.loading` reads and writes them.
"""

from .loading import load_config, parse_overrides, to_toml
from .schema import (
    RUN_ID_MAX,
    AortaConfig,
    CohortConfig,
    ComponentConfig,
    ComponentsConfig,
    DesignConfig,
    FitConfig,
    LimitsConfig,
    OptimizeConfig,
    OutputConfig,
    PenetrationConfig,
    ScoreConfig,
    SensitivityConfig,
    SweepConfig,
    check_run_id,
    seed_point,
)

__all__ = [
    "load_config",
    "parse_overrides",
    "to_toml",
    "RUN_ID_MAX",
    "AortaConfig",
    "CohortConfig",
    "ComponentConfig",
    "ComponentsConfig",
    "DesignConfig",
    "FitConfig",
    "LimitsConfig",
    "OptimizeConfig",
    "OutputConfig",
    "PenetrationConfig",
    "ScoreConfig",
    "SensitivityConfig",
    "SweepConfig",
    "check_run_id",
    "seed_point",
]
