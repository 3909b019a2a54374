"""CARLA / LMDrive routes -> `planning` samples (SOURCES.md 2.3 and 3, DESIGN.md 6).

One clip is one route folder. On the route's stride grid f = 4, 4+s, 4+2s, ... (f <= last
frame), a candidate needs f + 25 <= last frame (else it is skipped as `short_horizon`); its frames
are f-4 .. f, its waypoints the ego positions at f+5 .. f+25 and its target the far route node
of frame f, all in frame f's ego frame (`waypoints.to_ego`: x right, y forward, metres).

Routes come from `dataset_index.txt` when it exists (authoritative: LMDrive leaves routes under
32 frames out of it, so a folder it does not list is not an input), else from route folders
named `routes_*` that hold measurements, at most three folder levels below the raw root. The
HF release extracts to `TownXX/<route>/` while the index lists bare `<route>/`: a listed path
that is missing is matched by folder name against those discovered folders, and when exactly one
matches, its real relative path is the clip id. Index lines naming the same folder (after that
match and path normalisation) are one route; the first line wins. A listed route whose folder
is not on disk (a town not downloaded) is rejected as `missing_route`, one reject per candidate;
an unreadable folder or unreadable or invalid measurements are `bad_measurements`.
Measurements: `measurements_all.json` (a list indexed by frame) when present, else
`measurements/%04d.json`, read lazily. Images, chosen per frame from the folder listings:
`rgb_front/%04d.jpg` passed through when listed, else the top quarter (the 800x600 front view)
of `rgb_full/%04d.jpg` when listed. A frame in neither listing still gets the file of the
folder the route uses (`rgb_front/` when it exists or `rgb_full/` does not, else `rgb_full/`
cropped), and its samples are planned as usual: the executor rejects them as `missing_frame`
when the file cannot be read. So file presence is not part of the plan, and a frame restored
after a build is recovered by `--retry-rejects`.
"""

from __future__ import annotations

import math
import os
import re
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import RawLayoutError, UsageError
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
from .lmdrive import (
    INDEX_FILE,
    BadMeasurement,
    Measurements,
    Route,
    discover,
    listing,
    read_index,
    resolve_index,
)

TASK = "planning"
HISTORY = 4  # frames f-4 .. f
STEP = 5  # waypoint k is frame f + 5k (0.5 s at 10 Hz)
HORIZON = 25  # last waypoint frame f + 25
FPS = 10.0
EST_FRAME_BYTES = 100_000  # a q95 800x600 JPEG is ~100 KB
FRONT_CROP = (0.0, 0.0, 1.0, 0.25)  # rgb_full = front | left | right | rear, stacked
_TOWN = re.compile(r"town(\d\d)", re.IGNORECASE)
_WEATHER = re.compile(r"_w(\d+)_")
WEATHER_IDS = range(21)  # CARLA 0.9.10 presets 0 (ClearNoon) .. 20 (HardRainNight)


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
        try:
            items = raw.replace(",", " ").split() if isinstance(raw, str) else list(raw)
            if any(isinstance(w, bool | float) for w in items):
                raise TypeError
            weathers = tuple(sorted({int(w) for w in items}))
        except (TypeError, ValueError):
            raise UsageError(
                f"--val-weathers must be weather ids 0-20; found {raw!r}. "
                "Fix: pass e.g. --val-weathers 12,13,20."
            ) from None
        outside = [w for w in weathers if w not in WEATHER_IDS]
        if outside:
            raise UsageError(
                f"--val-weathers {','.join(map(str, outside))}: CARLA weather ids are 0..20 "
                "(0 = ClearNoon ... 20 = HardRainNight). Fix: pass ids in 0..20, e.g. "
                "--val-weathers 12,13,20 (LMDrive's validation weathers)."
            )
        object.__setattr__(self, "val_weathers", weathers)


def grid(n_frames: int, stride: int) -> list[int]:
    """Current-frame positions f = 4, 4+stride, ... with f <= n_frames - 1."""
    return list(range(HISTORY, n_frames, stride))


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
        "    rgb_front/%04d.jpg (800x600, copied), else rgb_full/%04d.jpg (800x2400, top\n"
        "      quarter), per frame"
    )
    Options = CarlaOptions

    def scan(self, raw: Path, options: SourceOptions) -> Iterator[ClipScan]:
        for route in self.scan_units(raw, options):
            yield from self.scan_unit(raw, options, route)

    def scan_unit(self, raw: Path, options: SourceOptions, unit: Any) -> list[ClipScan]:
        """One route's ClipScan: measurements read and every grid position judged."""
        if not isinstance(options, CarlaOptions):
            options = CarlaOptions(**options.to_dict())
        return [_scan_route(Path(raw), unit, options, template("carla", TASK))]

    def scan_units(self, raw: Path, options: SourceOptions) -> list[Route]:
        """The routes to scan (index or discovery), sorted; sets the notes."""
        raw = Path(raw)
        if not raw.is_dir():
            raise RawLayoutError(
                f"CARLA raw root {raw} is not a folder. Fix: pass --raw the folder that holds "
                f"{INDEX_FILE} or the routes_* folders."
            )
        has_index = (raw / INDEX_FILE).is_file()
        matched = 0
        if has_index:
            routes, matched = resolve_index(raw, read_index(raw))
        else:
            routes = discover(raw)
        self._notes = self._scan_notes(raw, routes, has_index, matched)
        if not routes:
            top = ", ".join(sorted(os.listdir(raw))[:8]) or "nothing"
            where = f"{raw / INDEX_FILE} lists no routes" if has_index else f"{raw} holds {top}"
            raise RawLayoutError(
                f"expected LMDrive route folders (routes_*_w<weather>_... with "
                f"measurements_all.json or measurements/); found none: {where}. "
                "Fix: extract the route tarballs under --raw."
            )
        return sorted(routes, key=lambda r: r.clip_id)

    def notes(self) -> list[str]:
        return list(getattr(self, "_notes", []))

    @staticmethod
    def _scan_notes(raw: Path, routes: list[Route], has_index: bool, matched: int) -> list[str]:
        if not has_index:
            return [
                f"no {INDEX_FILE}: {len(routes)} route folders discovered (routes_* with "
                "measurements)"
            ]
        notes = []
        if matched:
            first = next(r for r in sorted(routes, key=lambda r: r.clip_id) if r.listed)
            notes.append(
                f"{matched} routes listed in {INDEX_FILE} were found by folder name (e.g. "
                f"{first.listed}/ at {first.clip_id}/, as the HF release extracts them)"
            )
        listed = {r.clip_id for r in routes}
        unlisted = sorted({r.clip_id for r in discover(raw, check=False)} - listed)
        if unlisted:
            notes.append(
                f"{len(unlisted)} route folders not listed in {INDEX_FILE} were not read (the "
                "index is authoritative; LMDrive leaves out routes under 32 frames), e.g. "
                f"{unlisted[0]}"
            )
        return notes


def _scan_route(raw: Path, route: Route, options: CarlaOptions, tmpl: Template) -> ClipScan:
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
    unreadable: str | None = None
    try:
        names = listing(raw / clip_id, strict=True)
    except OSError as exc:  # strerror only: the message must not carry a local absolute path
        names, unreadable = None, f"{type(exc).__name__}: {exc.strerror or 'unreadable'}"

    def whole_route(
        detail: str, n_frames: int | None, input_: str | None, reason: str = "bad_measurements"
    ) -> ClipScan:
        split = _split(weather, options)
        if n_frames is None:
            reject = Reject(reason, detail, None, TASK, split, clip_id, None, input_)
            return ClipScan(clip_id, None, rejects=[reject], records=1)
        positions = grid(n_frames, options.stride)
        rejects = [
            Reject(reason, detail, f, TASK, split, clip_id, _sid(clip_id, f), input_)
            for f in positions
            if f + HORIZON <= n_frames - 1
        ]
        skipped = Counter({"short_horizon": len(positions) - len(rejects)})
        return ClipScan(clip_id, None, rejects, +skipped, records=len(positions))

    if names is None:
        line = f" (listed in {INDEX_FILE} line {route.index_line})" if route.index_line else ""
        if unreadable:
            detail = (
                f"{clip_id}/: route folder unreadable ({unreadable}){line}. Fix: make it readable"
            )
            return whole_route(detail, route.index_frames, None)
        if route.same_name:
            detail = (
                f"{clip_id}/: route folder missing{line}, and {len(route.same_name)} folders of "
                f"that name exist: {', '.join(route.same_name[:3])}. Fix: list the route by its "
                "path relative to the raw root"
            )
        else:
            detail = (
                f"{clip_id}/: route folder missing{line}. Fix: extract its tarball or drop the line"
            )
        return whole_route(detail, route.index_frames, None, "missing_route")
    try:
        meas = Measurements(raw, clip_id, names)
    except BadMeasurement as bad:
        return whole_route(str(bad), route.index_frames, bad.input)
    if weather is None:
        try:
            weather = int(meas.number(0, "weather_id"))
        except (BadMeasurement, ValueError) as bad:
            detail = f"{clip_id}: no _w<id>_ in the folder name and {bad}"
            return whole_route(detail, meas.n_frames, meas.input)
    split = "val" if weather in options.val_weathers else "train"

    has_front, has_full = bool(names.get("rgb_front")), bool(names.get("rgb_full"))
    front = _jpegs(raw / clip_id / "rgb_front") if has_front else set()
    full = _jpegs(raw / clip_id / "rgb_full") if has_full else set()
    use_full = has_full and not has_front  # the folder of a frame in neither listing
    route_ctx = _RouteContext(clip_id, town, weather, split, meas, front, full, use_full, tmpl)

    positions = grid(meas.n_frames, options.stride)
    samples: list[SampleSpec] = []
    rejects: list[Reject] = []
    skipped: Counter[str] = Counter()
    for f in positions:
        if f + HORIZON > meas.n_frames - 1:
            skipped["short_horizon"] += 1
            continue
        out = _sample(route_ctx, f)  # a missing image file is rejected by the executor
        if isinstance(out, SampleSpec):
            samples.append(out)
        else:
            rejects.append(out)
    task = None
    if samples:
        used = sorted({i for s in samples for i in s.frames or ()})
        files = []
        for i in used:
            folder, crop = route_ctx.image(i)
            files.append(FrameFile(i, f"{clip_id}/{folder}/{_jpg(i)}", time_s=i / FPS, crop=crop))
        task = ClipTask(clip_id, samples, files=files, est_bytes=EST_FRAME_BYTES * len(used))
    notes = []
    if route.index_frames is not None and route.index_frames != meas.n_frames:
        notes.append(
            f"{clip_id}: {INDEX_FILE} says {route.index_frames} frames, the measurements hold "
            f"{meas.n_frames} (the measurements are used)"
        )
    return ClipScan(clip_id, task, rejects, skipped, records=len(positions), notes=notes)


@dataclass(frozen=True)
class _RouteContext:
    clip_id: str
    town: int | None
    weather: int
    split: str
    meas: Measurements
    front: set[str]  # JPEG names listed in rgb_front/
    full: set[str]  # JPEG names listed in rgb_full/
    use_full: bool  # a frame in neither listing is looked for in rgb_full/ (no rgb_front/)
    tmpl: Template

    def image(self, i: int) -> tuple[str, tuple[float, float, float, float] | None]:
        """(folder, crop) of frame i's image: rgb_front as is, else rgb_full's front view; a
        frame in neither listing gets the route's folder (the executor finds the file missing)."""
        name = _jpg(i)
        if name in self.front:
            return "rgb_front", None
        if name in self.full or self.use_full:
            return "rgb_full", FRONT_CROP
        return "rgb_front", None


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
    except BadMeasurement as bad:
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
            "image_folder": ctx.image(f)[0],  # of frame f; earlier frames may differ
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
    names = listing(folder) or {}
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
