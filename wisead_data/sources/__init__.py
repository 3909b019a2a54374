"""The source registry: adding a source is one entry in `_SOURCES`."""

from __future__ import annotations

import importlib

from ..errors import UsageError
from .base import Source

# (name, module, class): imported on first use, so `wisead-data --help` stays light.
_SOURCES: list[tuple[str, str, str]] = [
    ("carla", "wisead_data.sources.carla", "CarlaSource"),
    ("lingoqa", "wisead_data.sources.lingoqa", "LingoQASource"),
    ("drama", "wisead_data.sources.drama", "DramaSource"),
]


def source_names() -> list[str]:
    return [name for name, _, _ in _SOURCES]


def get_source(name: str) -> Source:
    for known, module, cls in _SOURCES:
        if known == name:
            return getattr(importlib.import_module(module), cls)()  # type: ignore[no-any-return]
    raise UsageError(f"unknown source {name!r}; expected one of: {', '.join(source_names())}")


def all_sources() -> list[Source]:
    return [get_source(name) for name in source_names()]
