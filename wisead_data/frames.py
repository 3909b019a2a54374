"""Frame selection and pixels: the uniform 5-frame rule, GIF/video decoding, JPEG in and out.

Definitions (DESIGN section 6):
- uniform 5 frames over an inclusive range [a, b]: index_k = a + floor(k(b - a)/4 + 1/2);
- a time window [t0, t1] s on a video of fps f and n decoded frames: a = floor(t0 f),
  b = min(floor(t1 f), n - 1); b < a is a bad range; b = a repeats the one frame.
Frame counts always come from decoding, never from container metadata.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

N_FRAMES = 5


class FrameError(Exception):
    """A frame file or video that cannot be read (the caller turns it into a reject)."""


def uniform_indices(a: int, b: int, k: int = N_FRAMES) -> list[int]:
    """`k` indices spread uniformly over the inclusive range [a, b], both ends included.

    Exact integer arithmetic for floor(i(b - a)/(k - 1) + 1/2); not NumPy's half-to-even.
    """
    if b < a:
        raise ValueError(f"empty frame range [{a}, {b}]")
    if k == 1:
        return [a]
    span = b - a
    return [a + (2 * i * span + (k - 1)) // (2 * (k - 1)) for i in range(k)]


def window_range(t0: float, t1: float, fps: float, n: int) -> tuple[int, int] | None:
    """Inclusive frame range of the window [t0, t1] s, or None when it selects no frame."""
    a = math.floor(t0 * fps)
    b = min(math.floor(t1 * fps), n - 1)
    if a < 0 or b < a:
        return None
    return a, b


# ---------------------------------------------------------------------------------------------
# JPEG


@dataclass(frozen=True)
class EncodedFrame:
    data: bytes
    width: int
    height: int


def jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) read from a JPEG header without decoding pixels.

    Also refuses a truncated file (no end-of-image marker near its end), which the header
    alone would not reveal: a partial unzip or tarball must not pass into the corpus.
    """
    from PIL import Image

    if not data.startswith(b"\xff\xd8"):
        raise FrameError("not a JPEG (no SOI marker)")
    if b"\xff\xd9" not in data[-4096:]:
        raise FrameError(f"truncated JPEG ({len(data)} bytes, no end-of-image marker)")
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format != "JPEG":
                raise FrameError(f"not a JPEG ({im.format})")
            return int(im.width), int(im.height)
    except FrameError:
        raise
    except Exception as exc:  # PIL raises many types for a broken header
        raise FrameError(f"unreadable JPEG header ({exc})") from None


def decode_image(data: bytes) -> np.ndarray:
    """RGB uint8 pixels of an encoded image (JPEG, PNG, ...)."""
    import cv2

    if not data:
        raise FrameError("empty file (0 bytes)")
    try:
        arr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    except cv2.error as exc:
        raise FrameError(f"undecodable image ({str(exc).strip().splitlines()[-1]})") from None
    if arr is None:
        raise FrameError("undecodable image")
    return np.ascontiguousarray(arr[:, :, ::-1])


def encode_jpeg(rgb: np.ndarray, quality: int = 95) -> EncodedFrame:
    """JPEG bytes of RGB uint8 pixels (libjpeg via OpenCV; deterministic)."""
    import cv2

    ok, buf = cv2.imencode(
        ".jpg", np.ascontiguousarray(rgb[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)]
    )
    if not ok:
        raise FrameError("JPEG encoding failed")
    return EncodedFrame(buf.tobytes(), int(rgb.shape[1]), int(rgb.shape[0]))


def fit_max_side(rgb: np.ndarray, max_side: int | None) -> np.ndarray:
    """`rgb` scaled down (area filter) so that its longer side is at most `max_side`."""
    if not max_side:
        return rgb
    h, w = rgb.shape[:2]
    if max(h, w) <= max_side:
        return rgb
    import cv2

    scale = max_side / max(h, w)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    return cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)


def crop_fraction(rgb: np.ndarray, box: Sequence[float]) -> np.ndarray:
    """The part of `rgb` inside (x0, y0, x1, y1) given as fractions of width and height."""
    h, w = rgb.shape[:2]
    x0, y0, x1, y1 = box
    return rgb[round(y0 * h) : round(y1 * h), round(x0 * w) : round(x1 * w)]


def image_file_frame(
    data: bytes,
    *,
    crop: Sequence[float] | None = None,
    max_side: int | None = None,
    quality: int = 95,
) -> EncodedFrame:
    """A stored frame from an image file's bytes: JPEG passed through byte for byte unless a
    crop or resize is needed; anything else decoded once and encoded once as JPEG."""
    if data.startswith(b"\xff\xd8"):
        width, height = jpeg_size(data)  # also refuses a truncated file
        if crop is None and (not max_side or max(width, height) <= max_side):
            return EncodedFrame(data, width, height)
    rgb = decode_image(data)
    if crop is not None:
        rgb = crop_fraction(rgb, crop)
        if rgb.size == 0:
            raise FrameError(f"crop {tuple(crop)} leaves no pixels")
    return encode_jpeg(fit_max_side(rgb, max_side), quality)


# ---------------------------------------------------------------------------------------------
# GIF and video


@dataclass
class ClipFrames:
    """The frames a clip's samples need, picked from one decode of the clip.

    `n` is the frame count found by decoding (never container metadata); `frames` and `times`
    hold only the selected indices, so memory is bounded by what the samples use.
    """

    n: int
    fps: float | None
    frames: dict[int, np.ndarray]
    times: dict[int, float | None]
    passes: int = 1  # decoding passes over a video (2 only when its header miscounts frames)


# select(n, fps) -> the frame indices the samples need, for a clip of n frames at fps
Select = Callable[[int, float | None], set[int]]


def decode_gif(path: Path, select: Select) -> ClipFrames:
    """A GIF's selected frames, each composited to full RGB (palette, transparency and
    disposal honoured by Pillow's sequential seek), times from the frame durations.

    GIF clips are short (DRAMA: ~2 s at half resolution), so every frame is decoded and only
    the selected ones kept.
    """
    from PIL import Image, ImageSequence

    try:
        with Image.open(path) as im:
            if im.format != "GIF":
                raise FrameError(f"not a GIF ({im.format})")
            frames: list[np.ndarray] = []
            times: list[float | None] = []
            clock: float | None = 0.0
            for frame in ImageSequence.Iterator(im):
                frames.append(np.asarray(frame.convert("RGB")))
                times.append(None if clock is None else round(clock, 6))
                duration: Any = frame.info.get("duration")
                clock = None if (clock is None or not duration) else clock + duration / 1000.0
    except (FrameError, FileNotFoundError):
        raise
    except Exception as exc:
        raise FrameError(f"undecodable GIF ({type(exc).__name__}: {exc})") from None
    if not frames:
        raise FrameError("GIF has no frames")
    keep = select(len(frames), None)
    return ClipFrames(len(frames), None, {i: frames[i] for i in keep}, {i: times[i] for i in keep})


def _finite_fps(value: float) -> float | None:
    """The stream's frame rate, or None when the container gives none (0, NaN, inf)."""
    return float(value) if math.isfinite(value) and value > 0 else None


def _video_pass(path: Path, wanted: set[int]) -> tuple[int, float | None, dict[int, np.ndarray]]:
    """One sequential pass: every frame decoded (`grab`), only `wanted` ones converted."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise FrameError("undecodable video (OpenCV cannot open it)")
        fps = _finite_fps(cap.get(cv2.CAP_PROP_FPS))
        got: dict[int, np.ndarray] = {}
        n = 0
        while cap.grab():
            if n in wanted:
                ok, bgr = cap.retrieve()
                if not ok:
                    raise FrameError(f"frame {n} could not be decoded")
                got[n] = np.ascontiguousarray(bgr[:, :, ::-1])
            n += 1
    except cv2.error as exc:
        raise FrameError(f"undecodable video ({' '.join(str(exc).split())[:120]})") from None
    finally:
        cap.release()
    return n, fps, got


def decode_video(path: Path, select: Select, count_hint: int | None = None) -> ClipFrames:
    """A video's selected frames from (normally) one pass, counted by decoding.

    The header's frame count (or `count_hint`) is only a guess used to pick frames on the
    way; when decoding finds another count, the indices are recomputed from the decoded count
    and a second pass fetches the frames the guess missed. Memory holds selected frames only.
    """
    import cv2

    if not path.is_file():
        raise FileNotFoundError(path)
    if count_hint is None:
        cap = cv2.VideoCapture(str(path))
        frames_hint = cap.get(cv2.CAP_PROP_FRAME_COUNT) if cap.isOpened() else 0.0
        count_hint = int(frames_hint) if math.isfinite(frames_hint) and frames_hint > 0 else 0
        fps_hint = _finite_fps(cap.get(cv2.CAP_PROP_FPS)) if cap.isOpened() else None
        cap.release()
    else:
        fps_hint = None
    guess = select(count_hint, fps_hint) if count_hint > 0 else set()
    n, fps, got = _video_pass(path, guess)
    if n == 0:
        raise FrameError("video has no decodable frames")
    final = select(n, fps)
    passes = 1
    if final - set(got):
        _, _, more = _video_pass(path, final - set(got))
        got.update(more)
        passes = 2
        lost = sorted(final - set(got))
        if lost:  # the second pass decoded fewer frames than the first
            raise FrameError(f"frames {lost[:5]} decoded once but not twice (unstable file)")
    return ClipFrames(
        n,
        fps,
        {i: got[i] for i in final},
        {i: (i / fps if fps else None) for i in final},
        passes,
    )


def decode_clip(path: Path, kind: str, select: Select) -> ClipFrames:
    return decode_gif(path, select) if kind == "gif" else decode_video(path, select)
