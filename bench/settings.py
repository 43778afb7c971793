"""Settings of a plugin from what a user wrote, or one clear error naming the plugin. Shared by
problems, generators and refiners."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from bench.errors import BenchError, ConfigError

Model = TypeVar("Model", bound=BaseModel)


def coerce_settings(model: type[BaseModel], settings: Any, kind: str, name: str) -> Any:
    """``settings`` (None, a mapping, or an instance) as a validated ``model``; one clear
    ConfigError naming the plugin otherwise. Shared by problems, generators and refiners."""
    if settings is None:
        settings = {}
    if isinstance(settings, Mapping):
        from bench.values import bool_for_number

        refused = bool_for_number(model, settings)
        if refused:
            raise ConfigError(f"invalid settings for {kind} '{name}': {refused}")
        try:
            return model(**settings)
        except ValidationError as err:
            raise ConfigError(
                f"invalid settings for {kind} '{name}': {validation_message(err)}"
            ) from None
    if not isinstance(settings, model):
        raise ConfigError(f"settings for {kind} '{name}' must be {model.__name__}, "
                          f"got {type(settings).__name__}")
    return settings


def validation_message(err: ValidationError) -> str:
    """pydantic's errors as one line: ``field: message; field: message``."""
    parts = []
    for item in err.errors():
        where = ".".join(str(p) for p in item["loc"])
        message = item["msg"].removeprefix("Value error, ")
        parts.append(f"{where}: {message}" if where else message)
    return "; ".join(parts)


def error_line(err: Exception) -> str:
    """One line for what went wrong: pydantic's errors with their cause (the header alone,
    ``1 validation error for Manifest``, names none), else the error's first line."""
    if isinstance(err, ValidationError):
        return validation_message(err)
    return str(err).splitlines()[0] if str(err) else type(err).__name__


# A setting's ``json_schema_extra`` that makes it a command-line option too: a generator's
# setting so marked is also ``bench sample --NAME VALUE`` (a shortcut for --generator-set).
OPTION: dict[str, Any] = {"option": True}


def option_fields(model: type[BaseModel]) -> dict[str, str]:
    """``--flag`` -> setting name for each setting of ``model`` marked with :data:`OPTION`."""
    return {"--" + key.replace("_", "-"): key for key, info in model.model_fields.items()
            if isinstance(info.json_schema_extra, dict) and info.json_schema_extra.get("option")}


def describe_fields(model: type[BaseModel], values: BaseModel | None = None) -> dict[str, Any]:
    """Each setting of ``model`` with its value (in ``values``, else its default), default and
    meaning, as plain data (``bench describe-refiner`` and ``describe-generator``); a setting
    that is a command-line option too says which."""
    out = {}
    options = {key: flag for flag, key in option_fields(model).items()}
    for key, info in model.model_fields.items():
        default = info.get_default(call_default_factory=True)
        value = getattr(values, key) if values is not None else default
        out[key] = {"value": _plain(value), "default": _plain(default),
                    "description": info.description or ""}
        if key in options:
            out[key]["option"] = options[key]
    return out


def _plain(value: Any) -> Any:
    return value.model_dump(mode="json") if isinstance(value, BaseModel) else value


def merged(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``override`` on top, nested groups merged key by key."""
    out = dict(base)
    for key, value in override.items():
        out[key] = (merged(out[key], value) if isinstance(value, Mapping)
                    and isinstance(out.get(key), Mapping) else value)
    return out


def read_model(file: Path, model: type[Model]) -> Model:
    """The JSON file ``file`` validated as ``model`` (a run's manifest, a dataset's metadata);
    one error naming the file where it is not valid JSON or not a valid ``model``."""
    try:
        return model.model_validate_json(file.read_bytes())
    except (ValidationError, ValueError) as err:
        raise BenchError(f"{file} is corrupt: {error_line(err)}") from None

