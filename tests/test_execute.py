"""One clip through the executor: a video decoded once for samples with time windows (the
BDD-X shape), and image files read once for samples sharing frames (the CARLA shape)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from wisead_data.build.execute import ExecContext, run_clip
from wisead_data.sources.base import ClipTask, FrameFile, SampleSpec, VideoFile
from wisead_data.synthetic.pixels import decode_jpeg, encode_frame


def _spec(
    sid: str, window: tuple[float, float] | None = None, frames: tuple[int, ...] | None = None
) -> SampleSpec:
    return SampleSpec(
        id=sid,
        task="t",
        split="test",
        question="q",
        answer="a",
        references=["a"],
        template="x.t@1",
        meta={},
        record=0,
        window=window,
        frames=frames,
    )


def test_video_windows_one_decode_and_bad_range(tmp_path: Path) -> None:
    import cv2

    writer = cv2.VideoWriter(
        str(tmp_path / "v.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (96, 64)
    )
    for i in range(40):  # 4 s at 10 fps
        writer.write(np.ascontiguousarray(encode_frame(i, 96, 64)[:, :, ::-1]))
    writer.release()
    clip = ClipTask(
        "vid",
        [
            _spec("a", window=(0.0, 1.0)),  # frames 0..10
            _spec("b", window=(2.0, 2.0)),  # start == end: one frame, repeated
            _spec("c", window=(3.0, 9.0)),  # end past the video: clamped to frame 39
            _spec("d", window=(5.0, 6.0)),  # starts past the last frame: rejected
            _spec("e", window=(2.0, 1.0)),  # end < start: rejected, never swapped
        ],
        video=VideoFile("v.avi", "video"),
    )
    ctx = ExecContext("src", tmp_path, tmp_path / "out", "0" * 64)
    out = run_clip(clip, ctx)
    ids = {s["id"]: [int(f.rsplit("/", 1)[1]) for f in s["frame_ids"]] for s in out.samples}
    assert ids == {"a": [0, 3, 5, 8, 10], "b": [20] * 5, "c": [30, 32, 35, 37, 39]}
    assert [(r.sample_id, r.reason) for r in out.rejects] == [
        ("d", "bad_time_range"),
        ("e", "bad_time_range"),
    ]
    assert (
        out.rejects[0].detail
        == "window [5.0, 6.0] s selects no frame of the 40 decoded at 10.0 fps"
    )
    frames = {f["index"]: f for f in out.frames}
    assert sorted(frames) == sorted({i for v in ids.values() for i in v})  # each frame once
    assert all(decode_jpeg(f["image"]["bytes"])[0] == i for i, f in frames.items())
    assert out.samples[0]["frame_times"] == [0.0, 0.3, 0.5, 0.8, 1.0]


def test_files_read_once_and_a_missing_one_rejects_only_its_samples(tmp_path: Path) -> None:
    for i in range(8):
        if i == 6:
            continue  # frame 6 is missing
        buf = io.BytesIO()
        Image.fromarray(encode_frame(i, 64, 48)).save(buf, "JPEG", quality=90)
        (tmp_path / f"{i}.jpg").write_bytes(buf.getvalue())
    files = [FrameFile(i, f"{i}.jpg", time_s=i / 10) for i in range(8)]
    clip = ClipTask(
        "seq",
        [
            _spec("s4", frames=(0, 1, 2, 3, 4)),
            _spec("s5", frames=(1, 2, 3, 4, 5)),
            _spec("s7", frames=(3, 4, 5, 6, 7)),
        ],
        files=files,
    )
    out = run_clip(clip, ExecContext("src", tmp_path, tmp_path / "out", "0" * 64))
    assert [s["id"] for s in out.samples] == ["s4", "s5"]
    assert [(r.sample_id, r.reason, r.detail) for r in out.rejects] == [
        ("s7", "missing_frame", "6.jpg: file missing")
    ]
    assert [f["index"] for f in out.frames] == [0, 1, 2, 3, 4, 5]  # shared frames stored once
    for f in out.frames:
        assert f["image"]["bytes"] == (tmp_path / f"{f['index']}.jpg").read_bytes()
