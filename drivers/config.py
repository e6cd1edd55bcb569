"""Configuration dataclasses from TOML sections: unknown keys are named, not ignored."""

from __future__ import annotations

from dataclasses import fields

from drivers.errors import ConfigError


def build_config(kind, values: dict, where: str):
    """``kind(**values)``; a key ``kind`` lacks is refused with the keys it has."""
    known = {f.name for f in fields(kind)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown keys {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return kind(**values)
