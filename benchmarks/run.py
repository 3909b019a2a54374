"""Speed goals, each measured beside its baseline in the same run (`make bench`).

1. JPEG pass-through vs decode + re-encode of the same files (LingoQA, CARLA rgb_front).
2. One GIF decode for both DRAMA samples of a clip vs one decode per sample.
   One video pass for all of its segments vs one pass per segment (BDD-X shape).
3. A whole DRAMA build with 1 and with 2 workers (reported; the gain depends on the machine).

Exits non-zero when a goal is missed.
"""

from __future__ import annotations

import io
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from wisead_data import frames as fr  # noqa: E402
from wisead_data.build.pipeline import build  # noqa: E402
from wisead_data.synthetic.drama import make_release, write_gif  # noqa: E402
from wisead_data.synthetic.pixels import encode_frame  # noqa: E402


def best_of(fn: Callable[[], object], repeat: int = 3) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def jpeg_files(n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        img = encode_frame(i, 800, 600)
        img = np.clip(img.astype(np.int16) + rng.integers(-20, 20, img.shape), 0, 255)
        buf = io.BytesIO()
        Image.fromarray(img.astype(np.uint8)).save(buf, "JPEG", quality=90)
        out.append(buf.getvalue())
    return out


def bench_pass_through() -> tuple[str, float, float, float]:
    files = jpeg_files(40)
    ours = best_of(lambda: [fr.image_file_frame(d) for d in files])
    base = best_of(lambda: [fr.encode_jpeg(fr.decode_image(d), 95) for d in files])
    return "JPEG pass-through (40 x 800x600)", ours, base, 10.0


def bench_gif_once(tmp: Path) -> tuple[str, float, float, float]:
    gifs = []
    for i in range(10):
        path = tmp / f"clip{i}" / "movie.gif"
        write_gif(path, 40)
        gifs.append(path)

    def pick(n: int, fps: float | None) -> set[int]:
        return set(fr.uniform_indices(0, n - 1))

    def once() -> None:
        for g in gifs:
            clip = fr.decode_gif(g, pick)
            for _ in range(2):
                [clip.frames[i] for i in fr.uniform_indices(0, clip.n - 1)]

    def per_sample() -> None:
        for g in gifs:
            for _ in range(2):
                clip = fr.decode_gif(g, pick)
                [clip.frames[i] for i in fr.uniform_indices(0, clip.n - 1)]

    return "GIF decoded once per clip (10 x 40 frames)", best_of(once), best_of(per_sample), 1.6


def bench_video_once(tmp: Path) -> tuple[str, float, float, float]:
    import cv2

    path = tmp / "video.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 360))
    for i in range(600):  # 20 s at 30 fps
        writer.write(np.ascontiguousarray(encode_frame(i, 640, 360)[:, :, ::-1]))
    writer.release()
    windows = [(2.0 * k, 2.0 * k + 1.5) for k in range(8)]  # 8 segments, as in BDD-X

    def pick(w: tuple[float, float]) -> fr.Select:
        def select(n: int, fps: float | None) -> set[int]:
            rng = fr.window_range(w[0], w[1], fps or 30.0, n)
            return set(fr.uniform_indices(*rng)) if rng else set()

        return select

    def union(n: int, fps: float | None) -> set[int]:
        return set().union(*(pick(w)(n, fps) for w in windows))

    once = best_of(lambda: fr.decode_video(path, union), 2)
    per_segment = best_of(lambda: [fr.decode_video(path, pick(w)) for w in windows], 2)
    return "video decoded once for 8 segments (600 frames)", once, per_segment, 4.0


def bench_workers(tmp: Path) -> tuple[str, float, float, float]:
    raw = tmp / "drama"
    make_release(raw, extra_clips=80, extra_size=(960, 540))

    def run(workers: int) -> Callable[[], object]:
        def go() -> object:
            out = tmp / f"corpus-{workers}"
            shutil.rmtree(out, ignore_errors=True)
            return build("drama", raw, out, workers=workers, shard_size=2_000_000)

        return go

    return "DRAMA build, 2 workers vs 1", best_of(run(2), 1), best_of(run(1), 1), 0.0


def main() -> int:
    failed = 0
    print(f"{'benchmark':<46} {'ours s':>8} {'baseline s':>11} {'speed-up':>9} {'goal':>6}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        for name, ours, base, goal in (
            bench_pass_through(),
            bench_gif_once(tmp),
            bench_video_once(tmp),
            bench_workers(tmp),
        ):
            ratio = base / ours
            ok = ratio >= goal
            failed += not ok
            verdict = f"{goal:>5.1f}x" if goal else "  info"
            print(
                f"{name:<46} {ours:>8.3f} {base:>11.3f} {ratio:>8.1f}x {verdict}"
                f"{'' if ok else '  MISSED'}"
            )
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
