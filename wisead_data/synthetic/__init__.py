"""Small raw releases in the real layouts, for the demo and the tests."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from pathlib import Path

# source name -> module with make_release(root, *, seed=0)
_GENERATORS = {
    "carla": "wisead_data.synthetic.carla",
    "lingoqa": "wisead_data.synthetic.lingoqa",
    "drama": "wisead_data.synthetic.drama",
}


def generator(source: str) -> Callable[..., None]:
    return importlib.import_module(_GENERATORS[source]).make_release  # type: ignore[no-any-return]


def generator_names() -> list[str]:
    return list(_GENERATORS)


def make_release(source: str, root: Path, *, seed: int = 0) -> Path:
    generator(source)(root, seed=seed)
    return root
