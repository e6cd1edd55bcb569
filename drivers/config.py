"""Configuration dataclasses from TOML sections: unknown keys are named, not ignored."""

from __future__ import annotations

from dataclasses import fields

from drivers.errors import ConfigError, RobotAppError


# The TOML types a field of each annotation accepts (int where a float is asked is fine).
_ACCEPTS = {"float": (int, float), "int": (int,), "bool": (bool,), "str": (str,)}


def build_config(kind, values: dict, where: str):
    """``kind(**values)``; an unknown key, or a value of the wrong type, is refused naming the key."""
    known = {f.name: f for f in fields(kind)}
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    for key, value in values.items():
        annotation = str(known[key].type).replace(" ", "")
        accepts = _ACCEPTS.get(annotation)
        wrong_bool = isinstance(value, bool) and annotation in ("float", "int")
        if accepts is not None and (wrong_bool or not isinstance(value, accepts)):
            raise ConfigError(f"{where}: {key} = {value!r} must be {'a number' if annotation == 'float' else 'a ' + annotation}")
        if annotation.startswith("tuple[float") and (
                not isinstance(value, (list, tuple)) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                                for v in value)):
            raise ConfigError(f"{where}: {key} = {value!r} must be a list of numbers")
    try:
        return kind(**values)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    except RobotAppError as exc:  # a range check of the configuration (e.g. a press force above the limit)
        raise ConfigError(f"{where}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
