"""CARLA waypoints: the ego-frame transform, the text formatting and the strict parser.

The one place that knows the conventions of SOURCES.md section 3:

- Raw poses are LMDrive measurements: (`gps_x`, `gps_y`) = (north, east) in metres and the
  compass `theta` (0 = north, clockwise, radians).
- `lmdrive_local` is LMDrive's own transform, R(theta + pi/2)^T (p - e): x right, y = -forward.
- `to_ego` is the WiseAD text frame: LMDrive's local frame with y negated, so x right (+),
  y forward (+), metres.
- Text: every value rounded with `numpy.around(v, 1)` (half to even on the scaled value, as WiseAD
  does), `-0.0` normalised to `0.0`, written `({:.1f}, {:.1f})`, pairs joined by `", "`.
- `parse_waypoints` is strict: exactly `n` finite `(x, y)` pairs, or `WaypointParseError`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

from .errors import WaypointParseError

ArrayLike = np.ndarray | Sequence[float] | Sequence[Sequence[float]]

# A number as the formatter writes it (optional minus, digits, optional fraction); integers and
# a leading "+" are tolerated. No exponents, no "nan"/"inf", no bare ".5".
_NUMBER = r"[-+]?\d+(?:\.\d+)?"
_PAIR = re.compile(rf"^\s*({_NUMBER})\s*,\s*({_NUMBER})\s*$")
_PARENS = re.compile(r"\(([^()]*)\)")


def _points(points: ArrayLike) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (2,):
        arr = arr.reshape(1, 2)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"expected points of shape (k, 2), found shape {arr.shape}")
    return arr


def lmdrive_local(points: ArrayLike, ego: ArrayLike, theta: float) -> np.ndarray:
    """Points (k, 2) of (gps_x, gps_y) in LMDrive's local frame of the ego: x right, y = -forward.

    Exactly LMDrive's arithmetic (`R = rotation(theta + pi/2)`, `local = R.T @ (p - e)`), so the
    floats match the original pipeline bit for bit.
    """
    pts = _points(points)
    e = np.asarray(ego, dtype=np.float64).reshape(2)
    phi = np.pi / 2 + float(theta)
    with np.errstate(invalid="ignore"):  # NaN/inf poses give NaN quietly; callers reject them
        rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
        return (rot.T @ (pts - e).T).T


def to_ego(points: ArrayLike, ego: ArrayLike, theta: float) -> np.ndarray:
    """Points (k, 2) of (gps_x, gps_y) in the WiseAD text frame of the ego (x right, y forward).

    Un-rounded; `round_waypoints` gives the values the text holds. NaN in, NaN out: callers
    check `numpy.isfinite` (the CARLA scanner rejects such samples as `nan_pose`).
    """
    local = lmdrive_local(points, ego, theta)
    return np.stack([local[:, 0], -local[:, 1]], axis=1)


def round_waypoints(arr: ArrayLike) -> np.ndarray:
    """`numpy.around(v, 1)` of every value, with `-0.0` turned into `0.0` (idempotent)."""
    return np.around(np.asarray(arr, dtype=np.float64), 1) + 0.0


def format_point(point: ArrayLike) -> str:
    """`"(x, y)"` with one decimal each, rounded as `round_waypoints` does."""
    pts = _points(point)
    if pts.shape[0] != 1:
        raise ValueError(f"expected one (x, y) point, found {pts.shape[0]}")
    x, y = round_waypoints(pts)[0]
    return f"({x:.1f}, {y:.1f})"


def format_waypoints(arr: ArrayLike) -> str:
    """`"(x1, y1), (x2, y2), ..."`: every point as `format_point` writes it, joined by `", "`."""
    return ", ".join(format_point(p) for p in _points(arr))


def parse_waypoints(text: str, n: int = 5) -> np.ndarray:
    """The (n, 2) array of the `(x, y)` pairs in `text`, or `WaypointParseError`.

    `text` may be the whole answer sentence ("The next five passing waypoints are (..), ...")
    or the bare pairs. Every parenthesised group must be a pair of plain finite numbers, and there
    must be exactly `n` of them.
    """
    if not isinstance(text, str):
        raise WaypointParseError(
            f"waypoint text must be a string; found {type(text).__name__}. "
            "Fix: pass the model's decoded answer text."
        )
    snippet = text[:80]
    values: list[tuple[float, float]] = []
    for match in _PARENS.finditer(text):
        pair = _PAIR.match(match.group(1))
        if pair is None:
            raise WaypointParseError(
                f"expected {n} (x, y) pairs of plain numbers; found the group "
                f"{match.group(0)[:40]!r}, which is not two numbers, in {snippet!r}. "
                "Fix: the answer must hold only pairs like (1.2, -3.4)."
            )
        x, y = float(pair.group(1)), float(pair.group(2))
        if not (np.isfinite(x) and np.isfinite(y)):
            raise WaypointParseError(
                f"expected {n} finite (x, y) pairs; found the non-finite pair "
                f"{match.group(0)[:40]!r} in {snippet!r}. Fix: write finite metres."
            )
        values.append((x, y))
    if len(values) != n:
        raise WaypointParseError(
            f"expected {n} (x, y) pairs, found {len(values)}, in {snippet!r}. "
            f"Fix: the answer must list exactly {n} waypoints like (1.2, -3.4)."
        )
    return np.array(values, dtype=np.float64).reshape(n, 2)
