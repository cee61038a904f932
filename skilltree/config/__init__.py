"""Configuration: one dataclass per stage, composed into `Config`, and the presets.

Light by design (no torch, no simulator), so any module can read a configuration and
`--help` is fast. `skilltree.config.run` builds a `Config` from its layers.
"""

from skilltree.config.run import (
    Config,
    apply_overrides,
    build_config,
    config_from_dict,
    deep_merge,
    load_override_file,
)

__all__ = ["Config", "apply_overrides", "build_config", "config_from_dict", "deep_merge",
           "load_override_file"]
