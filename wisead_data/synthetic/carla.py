"""A small synthetic LMDrive release in the real layout (SOURCES.md 2.3), for tests and the demo.

`make_release(root, seed=...)` writes `dataset_index.txt` and five route folders whose ego poses
follow known analytic trajectories (`pose`), so a test can compute every expected waypoint
without the scanner. `routes(seed)` describes them; the structure is the same for every seed,
the numbers (origin, heading, speed, yaw rate) vary with it:

| route (weather) | frames | measurements, images | trajectory | planted defects |
|---|---|---|---|---|
| `routes_town01_short_w2_...` | 60 | `_all.json`, `rgb_front` | straight | NaN theta 0-2, 14 |
| `routes_town03_long_w12_...` | 72 | `%04d.json`, `rgb_full` | right turn | 0009.json: no gps_y |
| `Town05/routes_town05_..._w7_...` | 50 | `_all.json`, `rgb_front` | stop, start | no `0022.jpg` |
| `routes_town02_short_w13_...` | 40 | `%04d.json`, `rgb_full` | straight | NaN theta 0 |
| `routes_town04_short_w1_...` | 20 | `_all.json`, `rgb_front` | straight | not in the index |

Weathers 12 and 13 are `val`. The turn has command 2 (RIGHT); NaN theta also at frames 0-1 / 0-2
of the second and third route.

Frame i's pixels encode the number i (`pixels.encode_frame`); each `rgb_full` image stacks the
four 64x48 views front, left, right, rear with tags 0, 1, 2, 3 (so the front crop is 64x48).
Positions are gps (north, east) metres, theta the compass (0 = north, clockwise), 10 Hz.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from .pixels import encode_frame

VIEW_W, VIEW_H = 64, 48
FPS = 10.0
FAR_AHEAD_S = 5.0  # the far route node lies where the ego will be 5 s later ...
FAR_RIGHT_M = 1.3  # ... shifted this far to its right (a lane offset), so x is not zero


@dataclass(frozen=True)
class SyntheticRoute:
    clip_id: str
    n_frames: int
    weather: int
    measurements: Literal["all", "frames"]
    images: Literal["rgb_front", "rgb_full"]
    motion: Literal["straight", "right_turn", "start"]
    origin: tuple[float, float]  # gps (north, east) at t = 0
    heading: float  # compass radians at t = 0
    speed: float  # m/s (straight, right_turn); acceleration m/s^2 for "start"
    t_change: float = 0.0  # s: the turn begins / the ego starts moving
    yaw_rate: float = 0.0  # rad/s, positive = clockwise = a right turn
    in_index: bool = True
    nan_theta: tuple[int, ...] = ()
    missing_images: tuple[int, ...] = ()
    missing_keys: tuple[tuple[int, str], ...] = field(default=())  # (frame, key) pairs


def routes(seed: int = 0) -> list[SyntheticRoute]:
    """The routes `make_release(root, seed=seed)` writes."""
    rng = np.random.default_rng(seed)

    def origin() -> tuple[float, float]:
        return (float(rng.uniform(-300, 300)), float(rng.uniform(-300, 300)))

    def heading() -> float:
        return float(rng.uniform(0, 2 * math.pi))

    return [
        SyntheticRoute(
            "routes_town01_short_w2_11_16_08_27_10",
            60,
            2,
            "all",
            "rgb_front",
            "straight",
            origin(),
            heading(),
            float(rng.uniform(3, 8)),
            nan_theta=(0, 1, 2, 14),
        ),
        SyntheticRoute(
            "routes_town03_long_w12_11_20_10_05_44",
            72,
            12,
            "frames",
            "rgb_full",
            "right_turn",
            origin(),
            heading(),
            float(rng.uniform(4, 7)),
            t_change=1.5,
            yaw_rate=float(rng.uniform(0.2, 0.35)),
            nan_theta=(0, 1),
            missing_keys=((9, "gps_y"),),
        ),
        SyntheticRoute(
            "Town05/routes_town05_long_w7_11_28_18_28_35",
            50,
            7,
            "all",
            "rgb_front",
            "start",
            origin(),
            heading(),
            float(rng.uniform(1.5, 2.5)),
            t_change=2.0,
            nan_theta=(0, 1, 2),
            missing_images=(22,),
        ),
        SyntheticRoute(
            "routes_town02_short_w13_12_01_14_30_00",
            40,
            13,
            "frames",
            "rgb_full",
            "straight",
            origin(),
            heading(),
            float(rng.uniform(2, 5)),
            nan_theta=(0,),
        ),
        SyntheticRoute(
            "routes_town04_short_w1_12_02_09_00_00",
            20,
            1,
            "all",
            "rgb_front",
            "straight",
            origin(),
            heading(),
            float(rng.uniform(2, 5)),
            in_index=False,
        ),
    ]


def pose(route: SyntheticRoute, t: float) -> tuple[float, float, float, float]:
    """(gps_x north, gps_y east, theta, speed) of the ego at time t seconds (no NaN planted)."""
    n0, e0 = route.origin
    th0, v = route.heading, route.speed
    if route.motion == "straight":
        s, theta, speed = v * t, th0, v
    elif route.motion == "start":
        dt = max(0.0, t - route.t_change)
        s, theta, speed = 0.5 * v * dt * dt, th0, v * dt
    else:
        if t <= route.t_change:
            return n0 + v * t * math.cos(th0), e0 + v * t * math.sin(th0), th0, v
        n1 = n0 + v * route.t_change * math.cos(th0)
        e1 = e0 + v * route.t_change * math.sin(th0)
        w = route.yaw_rate
        theta = th0 + w * (t - route.t_change)
        north = n1 + v / w * (math.sin(theta) - math.sin(th0))
        east = e1 - v / w * (math.cos(theta) - math.cos(th0))
        return north, east, theta, v
    return n0 + s * math.cos(theta), e0 + s * math.sin(theta), theta, speed


def far_node(route: SyntheticRoute, t: float) -> tuple[float, float]:
    """The route's far node (`far_node_x`, `far_node_y`) as seen at time t."""
    north, east, theta, _ = pose(route, t + FAR_AHEAD_S)
    return north - FAR_RIGHT_M * math.sin(theta), east + FAR_RIGHT_M * math.cos(theta)


def command(route: SyntheticRoute, t: float) -> int:
    """RoadOption: 2 (RIGHT) from 1 s before the right turn on, else 4 (LANEFOLLOW)."""
    return 2 if route.motion == "right_turn" and t >= route.t_change - 1.0 else 4


def measurement(route: SyntheticRoute, i: int) -> dict[str, object]:
    """Frame i's measurements dict, as LMDrive's `base_agent.save()` writes it (a subset)."""
    t = i / FPS
    north, east, theta, speed = pose(route, t)
    far_x, far_y = far_node(route, t)
    near_x, near_y = pose(route, t + 1.5)[:2]
    cmd = command(route, t)
    m: dict[str, object] = {
        "gps_x": north,
        "gps_y": east,
        "x": east,
        "y": -north,
        "theta": math.nan if i in route.nan_theta else theta,
        "speed": speed,
        "target_speed": 6.0 if route.motion != "start" else speed,
        "steer": 0.3 if cmd == 2 else 0.0,
        "throttle": 0.5,
        "brake": False,
        "x_command": far_x,
        "y_command": far_y,
        "far_node_x": far_x,
        "far_node_y": far_y,
        "near_node_x": near_x,
        "near_node_y": near_y,
        "command": cmd,
        "gt_command": cmd,
        "weather_id": route.weather,
        "is_junction": cmd == 2,
        "should_slow": 0,
        "should_brake": 0,
    }
    for frame, key in route.missing_keys:
        if frame == i:
            m.pop(key, None)
    return m


def _jpeg(path: Path, pixels: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(pixels).save(path, format="JPEG", quality=92)


def write_route(root: Path, route: SyntheticRoute) -> None:
    folder = root / route.clip_id
    folder.mkdir(parents=True, exist_ok=True)
    frames = [measurement(route, i) for i in range(route.n_frames)]
    if route.measurements == "all":
        (folder / "measurements_all.json").write_text(json.dumps(frames), encoding="utf-8")
    else:
        (folder / "measurements").mkdir(exist_ok=True)
        for i, m in enumerate(frames):
            (folder / "measurements" / f"{i:04d}.json").write_text(json.dumps(m), "utf-8")
    image_dir = folder / route.images
    image_dir.mkdir(exist_ok=True)
    for i in range(route.n_frames):
        if i in route.missing_images:
            continue
        if route.images == "rgb_front":
            pixels = encode_frame(i, VIEW_W, VIEW_H, tag=0)
        else:
            pixels = np.concatenate([encode_frame(i, VIEW_W, VIEW_H, tag=v) for v in range(4)])
        _jpeg(image_dir / f"{i:04d}.jpg", pixels)


def make_release(root: Path, *, seed: int = 0) -> None:
    """Write the synthetic LMDrive tree of `routes(seed)` under `root` (about 0.5 MB)."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    lines = []
    for route in routes(seed):
        write_route(root, route)
        if route.in_index:
            lines.append(f"{route.clip_id}/ {route.n_frames}\n")
    (root / "dataset_index.txt").write_text("".join(lines), encoding="utf-8")
