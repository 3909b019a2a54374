"""CARLA / LMDrive routes -> `planning` samples (SOURCES.md 2.3 and 3, DESIGN.md 6).

One clip is one route folder. On the route's stride grid f = 4, 4+s, 4+2s, ... (f <= last
frame), a candidate needs f + 25 <= last frame (else it is skipped as `short_horizon`); its frames
are f-4 .. f, its waypoints the ego positions at f+5 .. f+25 and its target the far route node
of frame f, all in frame f's ego frame (`waypoints.to_ego`: x right, y forward, metres).

Routes come from `dataset_index.txt` when it exists (authoritative: LMDrive leaves routes under
32 frames out of it, so a folder it does not list is not an input), else from route folders
named `routes_*` that hold measurements, at most three folder levels below the raw root.
Measurements: `measurements_all.json` (a list indexed by frame) when present, else
`measurements/%04d.json`, read lazily. Images: `rgb_front/%04d.jpg` passed through when that
folder holds JPEGs, else the top quarter (the 800x600 front view) of `rgb_full/%04d.jpg`.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import AnnotationError, RawLayoutError, UsageError
from ..templates import Template, template
from ..waypoints import format_point, format_waypoints, round_waypoints, to_ego
from .base import (
    ClipScan,
    ClipTask,
    FrameFile,
    Reject,
    SampleSpec,
    Source,
    SourceOptions,
    resolve_inside,
)

TASK = "planning"
HISTORY = 4  # frames f-4 .. f
STEP = 5  # waypoint k is frame f + 5k (0.5 s at 10 Hz)
HORIZON = 25  # last waypoint frame f + 25
FPS = 10.0
EST_FRAME_BYTES = 60_000
INDEX_FILE = "dataset_index.txt"
ALL_FILE = "measurements_all.json"
FRAME_DIR = "measurements"
FRONT_CROP = (0.0, 0.0, 1.0, 0.25)  # rgb_full = front | left | right | rear, stacked
DISCOVERY_DEPTH = 3  # raw/routes_*, raw/Town01/routes_*, raw/data/Town01/routes_*
_TOWN = re.compile(r"town(\d\d)", re.IGNORECASE)
_WEATHER = re.compile(r"_w(\d+)_")
_FRAME_JSON = re.compile(r"^(\d+)\.json$")


@dataclass(frozen=True, kw_only=True)
class CarlaOptions(SourceOptions):
    stride: int = 10  # --stride: grid step between current frames
    val_weathers: tuple[int, ...] = (12, 13, 20)  # --val-weathers: weather ids of `val`

    def __post_init__(self) -> None:
        if isinstance(self.stride, bool) or not isinstance(self.stride, int) or self.stride < 1:
            raise UsageError(
                f"--stride must be a whole number >= 1; found {self.stride!r}. "
                "Fix: pass e.g. --stride 10 (the default)."
            )
        raw = self.val_weathers
        items = raw.replace(",", " ").split() if isinstance(raw, str) else list(raw)
        try:
            weathers = tuple(sorted({int(w) for w in items}))
        except (TypeError, ValueError):
            raise UsageError(
                f"--val-weathers must be weather ids 0-20; found {raw!r}. "
                "Fix: pass e.g. --val-weathers 12,13,20."
            ) from None
        object.__setattr__(self, "val_weathers", weathers)


def grid(n_frames: int, stride: int) -> list[int]:
    """Current-frame positions f = 4, 4+stride, ... with f <= n_frames - 1."""
    return list(range(HISTORY, n_frames, stride))


class _Bad(Exception):
    """A measurement that cannot be used; the message is the reject detail."""

    def __init__(self, detail: str, input: str | None = None) -> None:
        super().__init__(detail)
        self.input = input  # the measurements file or folder, when the whole route is bad


@dataclass(frozen=True)
class _Route:
    clip_id: str  # posix path of the route folder relative to the raw root
    index_frames: int | None = None  # frame count from dataset_index.txt
    index_line: int | None = None


class _Measurements:
    """A route's per-frame dicts from `measurements_all.json` or `measurements/%04d.json`."""

    def __init__(self, raw: Path, clip_id: str, names: dict[str, bool]) -> None:
        self._raw = raw
        self._clip = clip_id
        self._cache: dict[int, dict[str, Any]] = {}
        self._frames: list[Any] | None = None
        if ALL_FILE in names and not names[ALL_FILE]:
            self.input = f"{clip_id}/{ALL_FILE}"
            try:
                self._frames = _read_json(raw / self.input, self.input)
            except _Bad as bad:
                raise _Bad(str(bad), self.input) from None
            if not isinstance(self._frames, list):
                raise _Bad(
                    f"{self.input}: expected a JSON list of per-frame dicts, "
                    f"found a {type(self._frames).__name__}",
                    self.input,
                )
            self.n_frames = len(self._frames)
        elif names.get(FRAME_DIR):
            self.input = f"{clip_id}/{FRAME_DIR}"
            found = {}
            for name in os.listdir(raw / self.input):
                if m := _FRAME_JSON.match(name):
                    found[int(m.group(1))] = name
            if not found:
                raise _Bad(f"{self.input}/: expected %04d.json files, found none", self.input)
            self._files = found
            self.n_frames = max(found) + 1
        else:
            raise _Bad(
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
            value = _read_json(self._raw / rel, rel)
        else:
            raise _Bad(f"{self.where(i)}: file missing (frame {i} of {self.n_frames})")
        if not isinstance(value, dict):
            raise _Bad(f"{self.where(i)}: expected a dict, found {type(value).__name__}")
        self._cache[i] = value
        return value

    def number(self, i: int, *keys: str) -> float:
        """The first of `keys` that frame i has, as a float (NaN allowed); else `_Bad`."""
        entry = self.frame(i)
        key = next((k for k in keys if k in entry), None)
        if key is None:
            raise _Bad(f"{self.where(i)}: missing key {keys[0]!r}")
        value = entry[key]
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise _Bad(f"{self.where(i)}: key {key!r} should be a number, found {value!r:.40}")
        return float(value)


def _read_json(path: Path, rel: str) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise _Bad(f"{rel}: unreadable JSON ({type(exc).__name__}: {str(exc)[:80]})") from None


def _listing(path: Path) -> dict[str, bool] | None:
    """Entry name -> is a folder, for the folder `path`; None when it is not a folder."""
    try:
        with os.scandir(path) as it:
            return {e.name: e.is_dir() for e in it}
    except (FileNotFoundError, NotADirectoryError):
        return None


def _read_index(raw: Path) -> list[_Route]:
    path = raw / INDEX_FILE
    routes: dict[str, _Route] = {}
    for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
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
        clip_id = tokens[0].replace("\\", "/").strip("/")
        routes.setdefault(clip_id, _Route(clip_id, count, number))  # first line of a route wins
    return list(routes.values())


def _discover(raw: Path, *, check: bool = True) -> list[_Route]:
    """Folders `routes_*` up to DISCOVERY_DEPTH levels down; with `check`, only those holding
    measurements (without it, any such folder: used to report folders the index leaves out)."""
    found: list[_Route] = []

    def walk(folder: Path, rel: str, depth: int) -> None:
        names = _listing(folder) or {}
        for name in sorted(n for n, is_dir in names.items() if is_dir and not n.startswith(".")):
            sub_rel = f"{rel}/{name}" if rel else name
            if name.startswith("routes_"):
                inner = (_listing(folder / name) or {}) if check else {FRAME_DIR: True}
                if inner.get(FRAME_DIR) or (ALL_FILE in inner and not inner[ALL_FILE]):
                    found.append(_Route(sub_rel))
            elif depth < DISCOVERY_DEPTH:
                walk(folder / name, sub_rel, depth + 1)

    walk(raw, "", 1)
    return found


class CarlaSource(Source):
    name = "carla"
    tasks = (TASK,)
    splits = ("train", "val")
    layout = (
        "<raw>/dataset_index.txt ('<route_dir>/ <num_frames>' per line; optional: without it,\n"
        "  route folders routes_* up to 3 levels deep are discovered)\n"
        "<raw>/[TownXX/]routes_town01_short_w2_11_16_08_27_10/\n"
        "    measurements_all.json | measurements/%04d.json   per-frame gps_x, gps_y, theta,\n"
        "                                                      far_node_x, far_node_y, ...\n"
        "    rgb_front/%04d.jpg (800x600, copied) | rgb_full/%04d.jpg (800x2400, top quarter)"
    )
    Options = CarlaOptions

    def scan(self, raw: Path, options: SourceOptions) -> Iterator[ClipScan]:
        if not isinstance(options, CarlaOptions):
            options = CarlaOptions(**options.to_dict())
        raw = Path(raw)
        if not raw.is_dir():
            raise RawLayoutError(
                f"CARLA raw root {raw} is not a folder. Fix: pass --raw the folder that holds "
                f"{INDEX_FILE} or the routes_* folders."
            )
        has_index = (raw / INDEX_FILE).is_file()
        routes = _read_index(raw) if has_index else _discover(raw)
        self._notes = self._scan_notes(raw, routes, has_index)
        if not routes:
            top = ", ".join(sorted(os.listdir(raw))[:8]) or "nothing"
            where = f"{raw / INDEX_FILE} lists no routes" if has_index else f"{raw} holds {top}"
            raise RawLayoutError(
                f"expected LMDrive route folders (routes_*_w<weather>_... with "
                f"measurements_all.json or measurements/); found none: {where}. "
                "Fix: extract the route tarballs under --raw."
            )
        tmpl = template("carla", TASK)
        for route in sorted(routes, key=lambda r: r.clip_id):
            yield _scan_route(raw, route, options, tmpl)

    def notes(self) -> list[str]:
        return list(getattr(self, "_notes", []))

    @staticmethod
    def _scan_notes(raw: Path, routes: list[_Route], has_index: bool) -> list[str]:
        if not has_index:
            return [
                f"no {INDEX_FILE}: {len(routes)} route folders discovered (routes_* with "
                "measurements)"
            ]
        listed = {r.clip_id for r in routes}
        unlisted = sorted({r.clip_id for r in _discover(raw, check=False)} - listed)
        if not unlisted:
            return []
        return [
            f"{len(unlisted)} route folders not listed in {INDEX_FILE} were not read (the index "
            f"is authoritative; LMDrive leaves out routes under 32 frames), e.g. {unlisted[0]}"
        ]


def _scan_route(raw: Path, route: _Route, options: CarlaOptions, tmpl: Template) -> ClipScan:
    clip_id = resolve_inside(raw, route.clip_id)
    if clip_id is None:
        detail = (
            f"{INDEX_FILE} line {route.index_line}: route path {route.clip_id!r} escapes the raw "
            "root. Fix: list route folders relative to the raw root."
        )
        reject = Reject("path_escape", detail, record=None, task=TASK, clip_id=route.clip_id)
        return ClipScan(route.clip_id, None, rejects=[reject], records=1)
    folder = clip_id.rsplit("/", 1)[-1]
    town_m, weather_m = _TOWN.search(folder), _WEATHER.search(folder)
    town = int(town_m.group(1)) if town_m else None
    weather = int(weather_m.group(1)) if weather_m else None
    names = _listing(raw / clip_id)

    def whole_route(detail: str, n_frames: int | None, input_: str | None) -> ClipScan:
        split = _split(weather, options)
        if n_frames is None:
            reject = Reject("bad_measurements", detail, None, TASK, split, clip_id, None, input_)
            return ClipScan(clip_id, None, rejects=[reject], records=1)
        positions = grid(n_frames, options.stride)
        rejects = [
            Reject("bad_measurements", detail, f, TASK, split, clip_id, _sid(clip_id, f), input_)
            for f in positions
            if f + HORIZON <= n_frames - 1
        ]
        skipped = Counter({"short_horizon": len(positions) - len(rejects)})
        return ClipScan(clip_id, None, rejects, +skipped, records=len(positions))

    if names is None:
        line = f" (listed in {INDEX_FILE} line {route.index_line})" if route.index_line else ""
        detail = (
            f"{clip_id}/: route folder missing{line}. Fix: extract its tarball or drop the line"
        )
        return whole_route(detail, route.index_frames, None)
    try:
        meas = _Measurements(raw, clip_id, names)
    except _Bad as bad:
        return whole_route(str(bad), route.index_frames, bad.input)
    if weather is None:
        try:
            weather = int(meas.number(0, "weather_id"))
        except (_Bad, ValueError) as bad:
            detail = f"{clip_id}: no _w<id>_ in the folder name and {bad}"
            return whole_route(detail, meas.n_frames, meas.input)
    split = "val" if weather in options.val_weathers else "train"

    image_dir, crop = "rgb_front", None
    images = _jpegs(raw / clip_id / "rgb_front") if names.get("rgb_front") else set()
    if not images and names.get("rgb_full"):
        image_dir, crop = "rgb_full", FRONT_CROP
        images = _jpegs(raw / clip_id / "rgb_full")
    route_ctx = _RouteContext(clip_id, town, weather, split, meas, image_dir, images, tmpl)

    positions = grid(meas.n_frames, options.stride)
    samples: list[SampleSpec] = []
    rejects: list[Reject] = []
    skipped: Counter[str] = Counter()
    for f in positions:
        if f + HORIZON > meas.n_frames - 1:
            skipped["short_horizon"] += 1
            continue
        out = _sample(route_ctx, f)
        if isinstance(out, SampleSpec):
            samples.append(out)
        else:
            rejects.append(out)
    task = None
    if samples:
        used = sorted({i for s in samples for i in s.frames or ()})
        files = [
            FrameFile(i, f"{clip_id}/{image_dir}/{_jpg(i)}", time_s=i / FPS, crop=crop)
            for i in used
        ]
        task = ClipTask(clip_id, samples, files=files, est_bytes=EST_FRAME_BYTES * len(used))
    return ClipScan(clip_id, task, rejects, skipped, records=len(positions))


@dataclass(frozen=True)
class _RouteContext:
    clip_id: str
    town: int | None
    weather: int
    split: str
    meas: _Measurements
    image_dir: str  # "rgb_front" or "rgb_full"
    images: set[str]  # JPEG names listed in image_dir
    tmpl: Template


def _sample(ctx: _RouteContext, f: int) -> SampleSpec | Reject:
    """The sample at current frame f (its horizon known to fit), or its reject."""
    meas, clip_id, sid = ctx.meas, ctx.clip_id, _sid(ctx.clip_id, f)

    def reject(reason: str, detail: str) -> Reject:
        return Reject(reason, detail, f, TASK, ctx.split, clip_id, sid, meas.input)

    try:
        ego = np.array([meas.number(f, "gps_x"), meas.number(f, "gps_y")])
        theta = meas.number(f, "theta")
        target = np.array(
            [meas.number(f, "far_node_x", "x_command"), meas.number(f, "far_node_y", "y_command")]
        )
        future = np.array(
            [
                [meas.number(f + STEP * k, "gps_x"), meas.number(f + STEP * k, "gps_y")]
                for k in range(1, HORIZON // STEP + 1)
            ]
        )
    except _Bad as bad:
        return reject("bad_measurements", str(bad))
    if not (np.isfinite(ego).all() and math.isfinite(theta)):
        return reject(
            "nan_pose",
            f"{meas.where(f)}: non-finite pose gps=({ego[0]}, {ego[1]}) theta={theta} at the "
            f"current frame {f}",
        )
    tp_raw, wp_raw = to_ego(target, ego, theta)[0], to_ego(future, ego, theta)
    if not (np.isfinite(tp_raw).all() and np.isfinite(wp_raw).all()):
        return reject(
            "nan_pose",
            f"{meas.where(f)}: non-finite target or future position in frames {f} .. {f + HORIZON}",
        )
    window = tuple(range(f - HISTORY, f + 1))
    missing = [f"{clip_id}/{ctx.image_dir}/{_jpg(i)}" for i in window if _jpg(i) not in ctx.images]
    if missing:
        return reject(
            "missing_frame",
            f"{', '.join(missing)}: file missing (frames {window[0]} .. {f} of sample {sid})",
        )
    tp, wp = round_waypoints(tp_raw), round_waypoints(wp_raw)
    answer = str(ctx.tmpl.answer).format(waypoints=format_waypoints(wp))
    entry = meas.frame(f)
    return SampleSpec(
        id=sid,
        task=TASK,
        split=ctx.split,
        question=ctx.tmpl.question.format(target=format_point(tp)),
        answer=answer,
        references=[answer],
        template=ctx.tmpl.ref,
        meta={
            "route": clip_id,
            "town": ctx.town,
            "weather": ctx.weather,
            "frame": f,
            "route_frames": meas.n_frames,
            "speed": _finite_or_none(entry.get("speed")),
            "command": _int_or_none(entry.get("command")),
            "image_folder": ctx.image_dir,
            "target_raw": [float(v) for v in tp_raw],
            "waypoints_raw": [[float(x), float(y)] for x, y in wp_raw],
        },
        record=f,
        input=meas.input,
        frames=window,
        target_point=[float(v) for v in tp],
        waypoints=[[float(x), float(y)] for x, y in wp],
    )


def _sid(clip_id: str, f: int) -> str:
    return f"carla/{clip_id}/{f:04d}"


def _jpg(i: int) -> str:
    return f"{i:04d}.jpg"


def _jpegs(folder: Path) -> set[str]:
    names = _listing(folder) or {}
    return {n for n, is_dir in names.items() if not is_dir and n.endswith(".jpg")}


def _split(weather: int | None, options: CarlaOptions) -> str | None:
    if weather is None:
        return None
    return "val" if weather in options.val_weathers else "train"


def _finite_or_none(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _int_or_none(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None
