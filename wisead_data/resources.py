"""Locate the top-level `templates/`, `schemas/` and `manifests/` folders.

In a source checkout (and an editable install) they sit beside the package; in a wheel they are
force-included as `wisead_data/_data/<name>`.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def resource_dir(name: str) -> Path:
    for candidate in (_PACKAGE / "_data" / name, _PACKAGE.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"wisead-data resource folder {name!r} not found beside {_PACKAGE}")
