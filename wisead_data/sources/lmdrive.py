"""The LMDrive release on disk: the route index, route discovery and per-frame measurements.

Which routes exist (`dataset_index.txt`, authoritative when present, else folders named
`routes_*` holding measurements), and each route's frames from `measurements_all.json` (a list
indexed by frame) or `measurements/%04d.json`. Used by `sources/carla.py`.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..errors import AnnotationError
from .base import resolve_inside

INDEX_FILE = "dataset_index.txt"
ALL_FILE = "measurements_all.json"
FRAME_DIR = "measurements"
DISCOVERY_DEPTH = 3  # raw/routes_*, raw/Town01/routes_*, raw/data/Town01/routes_*
FRAME_JSON = re.compile(r"^(\d+)\.json$")


class BadMeasurement(Exception):
    """A measurement that cannot be used; the message is the reject detail."""

    def __init__(self, detail: str, input: str | None = None) -> None:
        super().__init__(detail)
        self.input = input  # the measurements file or folder, when the whole route is bad


@dataclass(frozen=True)
class Route:
    clip_id: str  # posix path of the route folder relative to the raw root
    index_frames: int | None = None  # frame count from dataset_index.txt
    index_line: int | None = None
    listed: str | None = None  # the index's path when it was matched by name to clip_id
    same_name: tuple[str, ...] = ()  # folders of the listed name when the match is ambiguous


class Measurements:
    """A route's per-frame dicts from `measurements_all.json` or `measurements/%04d.json`."""

    def __init__(self, raw: Path, clip_id: str, names: dict[str, bool]) -> None:
        self._raw = raw
        self._clip = clip_id
        self._cache: dict[int, dict[str, Any]] = {}
        self._frames: list[Any] | None = None
        if ALL_FILE in names and not names[ALL_FILE]:
            self.input = f"{clip_id}/{ALL_FILE}"
            try:
                self._frames = read_json(raw / self.input, self.input)
            except BadMeasurement as bad:
                raise BadMeasurement(str(bad), self.input) from None
            if not isinstance(self._frames, list):
                raise BadMeasurement(
                    f"{self.input}: expected a JSON list of per-frame dicts, "
                    f"found a {type(self._frames).__name__}",
                    self.input,
                )
            self.n_frames = len(self._frames)
        elif names.get(FRAME_DIR):
            self.input = f"{clip_id}/{FRAME_DIR}"
            found = {}
            try:
                listing = os.listdir(raw / self.input)
            except OSError as exc:
                raise BadMeasurement(
                    f"{self.input}/: unreadable folder ({type(exc).__name__}: {exc.strerror})",
                    self.input,
                ) from None
            for name in listing:
                if m := FRAME_JSON.match(name):
                    found[int(m.group(1))] = name
            if not found:
                raise BadMeasurement(
                    f"{self.input}/: expected %04d.json files, found none", self.input
                )
            self._files = found
            self.n_frames = max(found) + 1
        else:
            raise BadMeasurement(
                f"{clip_id}/: expected {ALL_FILE} or {FRAME_DIR}/%04d.json, found neither. "
                "Fix: extract the route's full tarball"
            )

    def where(self, i: int) -> str:
        if self._frames is not None:
            return f"{self.input}[{i}]"
        return f"{self.input}/{i:04d}.json"

    def frame(self, i: int) -> dict[str, Any]:
        if i in self._cache:
            return self._cache[i]
        if self._frames is not None:
            value = self._frames[i] if 0 <= i < len(self._frames) else None
        elif i in self._files:
            rel = f"{self.input}/{self._files[i]}"
            value = read_json(self._raw / rel, rel)
        else:
            raise BadMeasurement(f"{self.where(i)}: file missing (frame {i} of {self.n_frames})")
        if not isinstance(value, dict):
            raise BadMeasurement(f"{self.where(i)}: expected a dict, found {type(value).__name__}")
        self._cache[i] = value
        return value

    def number(self, i: int, *keys: str) -> float:
        """The first of `keys` that frame i has, as a float (NaN allowed); else `BadMeasurement`."""
        entry = self.frame(i)
        key = next((k for k in keys if k in entry), None)
        if key is None:
            raise BadMeasurement(f"{self.where(i)}: missing key {keys[0]!r}")
        value = entry[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise BadMeasurement(
                f"{self.where(i)}: key {key!r} should be a number, found {value!r:.40}"
            )
        return float(value)


def read_json(path: Path, rel: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else str(exc)[:80]
        raise BadMeasurement(f"{rel}: unreadable JSON ({type(exc).__name__}: {reason})") from None


def listing(path: Path, *, strict: bool = False) -> dict[str, bool] | None:
    """Entry name -> is a folder, for the folder `path`; None when it is not a folder (or, unless
    `strict`, cannot be listed: with `strict` that OSError is raised)."""
    try:
        with os.scandir(path) as it:
            return {e.name: e.is_dir() for e in it}
    except (FileNotFoundError, NotADirectoryError):
        return None
    except OSError:
        if strict:
            raise
        return None


def read_index(raw: Path) -> list[Route]:
    """The index's lines as routes, in file order, paths as written (minus outer slashes)."""
    path = raw / INDEX_FILE
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise AnnotationError(
            f"{path}: cannot be read ({type(exc).__name__}: {str(exc)[:80]}); expected UTF-8 "
            "text with one '<route_dir>/ <num_frames>' per line. Fix: re-save it as UTF-8 (or "
            f"make it readable), or delete {INDEX_FILE} to discover the route folders instead."
        ) from None
    routes: list[Route] = []
    for number, line in enumerate(lines, start=1):
        tokens = line.split()
        if not tokens:
            continue
        count: int | None = None
        if len(tokens) > 1:
            try:
                count = int(tokens[1])
            except ValueError:
                raise AnnotationError(
                    f"{path} line {number}: expected '<route_dir>/ <num_frames>', found "
                    f"{line.strip()[:80]!r}. Fix: repair the line or delete {INDEX_FILE} to "
                    "discover the route folders instead."
                ) from None
        routes.append(Route(tokens[0].replace("\\", "/").strip("/"), count, number))
    return routes


def resolve_index(raw: Path, listed: list[Route]) -> tuple[list[Route], int]:
    """The index's routes with normalised paths, a missing path matched by folder name to the
    one discovered route folder of that name, and each folder kept once (its first line wins).
    Also returns how many routes were matched by name."""
    discovered: dict[str, list[str]] | None = None
    routes: dict[str, Route] = {}
    matched = 0
    for route in listed:
        clip_id = resolve_inside(raw, route.clip_id)
        if clip_id is None:  # escapes the root: `_scan_route` rejects it as path_escape
            routes.setdefault(route.clip_id, route)
            continue
        route = Route(clip_id, route.index_frames, route.index_line)
        if not os.path.isdir(raw / clip_id):
            if discovered is None:
                discovered = {}
                for found in discover(raw):
                    discovered.setdefault(found.clip_id.rsplit("/", 1)[-1], []).append(
                        found.clip_id
                    )
            same = discovered.get(clip_id.rsplit("/", 1)[-1], [])
            suffix = [c for c in same if c.endswith("/" + clip_id)]  # a/b listed, x/a/b found
            if len(same) == 1 or len(suffix) == 1:
                real = same[0] if len(same) == 1 else suffix[0]
                route = Route(real, route.index_frames, route.index_line, listed=clip_id)
            elif same:
                route = replace(route, same_name=tuple(same))
        if route.clip_id not in routes:
            routes[route.clip_id] = route
            matched += route.listed is not None
    return list(routes.values()), matched


def discover(raw: Path, *, check: bool = True) -> list[Route]:
    """Folders `routes_*` up to DISCOVERY_DEPTH levels down; with `check`, only those holding
    measurements (without it, any such folder: used to report folders the index leaves out)."""
    found: list[Route] = []

    def walk(folder: Path, rel: str, depth: int) -> None:
        names = listing(folder) or {}
        for name in sorted(n for n, is_dir in names.items() if is_dir and not n.startswith(".")):
            sub_rel = f"{rel}/{name}" if rel else name
            if name.startswith("routes_"):
                inner = (listing(folder / name) or {}) if check else {FRAME_DIR: True}
                if inner.get(FRAME_DIR) or (ALL_FILE in inner and not inner[ALL_FILE]):
                    found.append(Route(sub_rel))
            elif depth < DISCOVERY_DEPTH:
                walk(folder / name, sub_rel, depth + 1)

    walk(raw, "", 1)
    return found
