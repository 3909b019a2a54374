"""A small raw DRAMA release in the real layout, with the dirty cases of SOURCES.md 2.2.

`integrated_output_v2.json` at the root, clips under `combined/<YYYY-MMDD-HHMMSS>/<frame>/`
and `combined/titan/clip_<n>_<frame>/`, each with `frame_<frame>.png` (key frame, full size),
`flow_<frame>.png` and `movie.gif` (half size). GIF frame i shows the number i
(`synthetic.pixels`), so a test can prove which frames a build took.
"""

from __future__ import annotations

import json
import random
from pathlib import Path
from typing import Any

from PIL import Image

from .pixels import encode_frame

URL = "https://s3-us-west-2.amazonaws.com/hrius.scaleapi/data/drama/"
GIF_SIZE = (64, 48)  # half the key frame, as in the release
SUGGESTIONS = [
    "(must) Stop",
    "be aware or cautious (of the important object, in case it might effect in future but no "
    "direct influence)",
    "Carefully manoeuvre (around the important object)",
    "Slow down",
    "Follow the vehicle ahead",
    "Yield",
    "Start moving",
    "Accelerate",
]
CAPTIONS = [
    "There is a pedestrian wearing a gray sweater, walking on the right side of the road.",
    "The white van in front is braking at the intersection.",
    "A cyclist is crossing the road from the left.",
    "The traffic light ahead has turned red.",
]


def write_gif(
    path: Path,
    n_frames: int,
    disposal: int = 1,
    duration: int = 100,
    size: tuple[int, int] = GIF_SIZE,
) -> None:
    """An animated GIF of `n_frames` frames of `size` (w, h); frame i encodes the number i."""
    w, h = size
    images = [Image.fromarray(encode_frame(i, w, h)) for i in range(n_frames)]
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(
        path,
        save_all=True,
        append_images=images[1:],
        duration=duration,
        loop=0,
        disposal=disposal,
    )


def _clip_files(root: Path, folder: str, frame: str, n_frames: int | None, **gif: Any) -> None:
    d = root / "combined" / folder
    d.mkdir(parents=True, exist_ok=True)
    w, h = GIF_SIZE
    Image.fromarray(encode_frame(0, 2 * w, 2 * h)).save(d / f"frame_{frame}.png")
    Image.fromarray(encode_frame(1, 2 * w, 2 * h)).save(d / f"flow_{frame}.png")
    if n_frames:
        write_gif(d / "movie.gif", n_frames, **gif)


def _record(
    folder: str,
    frame: str,
    *,
    caption: str,
    suggestion: str,
    risk: str = "Yes",
    geometry: Any = None,
    clip_ref: str | None = None,
) -> dict[str, Any]:
    base = f"{URL}combined/{folder}/"
    return {
        "s3_fileUrl": f"{base}frame_{frame}.png",
        "s3_instructionReference": clip_ref or f"{base}movie.gif",
        "Risk": risk,
        "Caption": caption,
        "Intention of Ego-vehicle": "go straight",
        "Suggestions (to the ego car)": suggestion,
        "geometry": [["612", "301"], ["668", "301"], ["668", "452"], ["612", "452"]]
        if geometry is None
        else geometry,
    }


def make_release(
    root: Path, *, seed: int = 0, extra_clips: int = 4, extra_size: tuple[int, int] = GIF_SIZE
) -> None:
    """Write the release under `root`: 11 fixed clips with dirty cases + `extra_clips` clean
    ones (GIFs of `extra_size`, e.g. the release's 960x540 for benchmarks)."""
    rng = random.Random(seed)
    root.mkdir(parents=True, exist_ok=True)
    records: list[Any] = []

    def clip(folder: str, frame: str, n_frames: int | None, **kw: Any) -> dict[str, Any]:
        gif = {k: kw.pop(k) for k in ("disposal", "duration", "size") if k in kw}
        _clip_files(root, folder, frame, n_frames, **gif)
        rec = _record(folder, frame, **kw)
        records.append(rec)
        return rec

    clip("titan/clip_305_000786", "000786", 12, caption=CAPTIONS[0], suggestion="Slow down")
    clip(
        "2020-0228-102841/035738",
        "035738",
        7,
        caption="  " + CAPTIONS[1] + " \n",
        suggestion=SUGGESTIONS[2],
        geometry=[[10, 20], [30, 20], [30, 40], [10, 40]],
    )
    clip(
        "2020-0228-102841/035912",
        "035912",
        9,
        risk="No",
        caption="N/A",
        suggestion="N/A",
        geometry=[],
    )
    clip("titan/clip_650_000342", "000342", 20, caption=CAPTIONS[2], suggestion="N/A")
    clip("2020-0301-090000/000120", "000120", None, caption=CAPTIONS[3], suggestion="Yield")
    clip("2020-0301-090000/000480", "000480", None, caption=CAPTIONS[0], suggestion="(must) Stop")
    (root / "combined/2020-0301-090000/000480/movie.gif").write_bytes(b"GIF89a not really")
    escape = _record("2020-0301-090000/000999", "000999", caption=CAPTIONS[1], suggestion="Yield")
    escape["s3_instructionReference"] = f"{URL}combined/../../outside/movie.gif"
    records.append(escape)
    bad = _record("titan/clip_1_000001", "000001", caption=CAPTIONS[1], suggestion="Yield")
    del bad["Caption"]
    records.append(bad)
    # a non-GIF clip reference: the build falls back to movie.gif beside the key frame
    clip(
        "titan/clip_77_000100",
        "000100",
        3,
        caption=CAPTIONS[3],
        suggestion="Start moving",
        clip_ref=f"{URL}combined/titan/clip_77_000100/movie.mp4",
    )
    clip("2020-0302-120000/001000", "001000", 1, caption=CAPTIONS[2], suggestion="Accelerate")
    clip(
        "2020-0302-120000/002000",
        "002000",
        40,
        disposal=2,
        duration=50,
        caption=CAPTIONS[1],
        suggestion=SUGGESTIONS[1],
    )
    for i in range(extra_clips):
        frame = f"{3000 + i:06d}"
        clip(
            f"2020-0303-100000/{frame}",
            frame,
            rng.randint(5, 30),
            size=extra_size,
            caption=rng.choice(CAPTIONS),
            suggestion=rng.choice(SUGGESTIONS),
            risk=rng.choice(["Yes", "No"]),
        )
    (root / "integrated_output_v2.json").write_text(json.dumps(records, indent=1))
