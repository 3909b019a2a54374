"""frames.py: the uniform 5-frame rule, JPEG pass-through and encoding, GIF decoding."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image

from wisead_data import frames as fr
from wisead_data.synthetic.drama import write_gif
from wisead_data.synthetic.pixels import decode_frame, decode_jpeg, encode_frame


@given(st.integers(0, 10_000), st.integers(0, 10_000))
def test_uniform_indices_sorted_in_range_with_endpoints(a: int, span: int) -> None:
    b = a + span
    idx = fr.uniform_indices(a, b)
    assert len(idx) == 5
    assert idx == sorted(idx)
    assert idx[0] == a and idx[-1] == b
    assert all(a <= i <= b for i in idx)
    # the definition, in exact rational arithmetic: a + floor(k(b - a)/4 + 1/2)
    assert idx == [a + math.floor(k * span / 4 + 0.5) for k in range(5)]


@pytest.mark.parametrize(
    ("a", "b", "expected"),
    [
        (0, 0, [0, 0, 0, 0, 0]),
        (0, 1, [0, 0, 1, 1, 1]),
        (0, 2, [0, 1, 1, 2, 2]),
        (0, 3, [0, 1, 2, 2, 3]),
        (0, 4, [0, 1, 2, 3, 4]),
        (0, 6, [0, 2, 3, 5, 6]),
        (0, 11, [0, 3, 6, 8, 11]),
        (10, 13, [10, 11, 12, 12, 13]),
    ],
)
def test_uniform_indices_small_ranges_exact(a: int, b: int, expected: list[int]) -> None:
    # ties round half up (k(b-a)/4 = x.5), never NumPy's half-to-even
    assert fr.uniform_indices(a, b) == expected


def test_uniform_indices_empty_range_raises() -> None:
    with pytest.raises(ValueError, match=r"empty frame range \[5, 4\]"):
        fr.uniform_indices(5, 4)


def test_window_range() -> None:
    assert fr.window_range(0, 11, 30.0, 1200) == (0, 330)
    assert fr.window_range(22, 3230, 30.0, 1200) == (660, 1199)  # end clamped to the video
    assert fr.window_range(5, 5, 30.0, 1200) == (150, 150)  # start == end: one frame
    assert fr.window_range(12, 9, 30.0, 1200) is None  # end < start
    assert fr.window_range(41, 45, 30.0, 1200) is None  # start past the last frame


def _jpeg(number: int, w: int = 64, h: int = 48, quality: int = 90) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(encode_frame(number, w, h)).save(buf, "JPEG", quality=quality)
    return buf.getvalue()


def test_jpeg_pass_through_is_byte_identical() -> None:
    data = _jpeg(7)
    enc = fr.image_file_frame(data)
    assert enc.data is data
    assert (enc.width, enc.height) == (64, 48)
    assert fr.jpeg_size(data) == (64, 48)


def test_jpeg_larger_than_max_side_is_resized_once() -> None:
    enc = fr.image_file_frame(_jpeg(9, 128, 96), max_side=64, quality=90)
    assert (enc.width, enc.height) == (64, 48)
    assert decode_jpeg(enc.data) == (9, 0)
    # within the limit: still passed through
    small = _jpeg(3)
    assert fr.image_file_frame(small, max_side=64).data is small


def test_crop_top_quarter_of_stacked_views() -> None:
    views = [encode_frame(42, 64, 48, tag=t) for t in range(4)]
    stacked = np.concatenate(views, axis=0)  # 64 x 192, front view on top
    buf = io.BytesIO()
    Image.fromarray(stacked).save(buf, "JPEG", quality=95)
    enc = fr.image_file_frame(buf.getvalue(), crop=(0.0, 0.0, 1.0, 0.25), quality=95)
    assert (enc.width, enc.height) == (64, 48)
    assert decode_jpeg(enc.data) == (42, 0)


def test_png_is_encoded_as_jpeg() -> None:
    buf = io.BytesIO()
    Image.fromarray(encode_frame(5, 64, 48)).save(buf, "PNG")
    enc = fr.image_file_frame(buf.getvalue(), quality=95)
    assert enc.data.startswith(b"\xff\xd8")
    assert decode_jpeg(enc.data) == (5, 0)


def test_broken_jpeg_raises_frame_error() -> None:
    with pytest.raises(fr.FrameError, match="unreadable JPEG header"):
        fr.image_file_frame(b"\xff\xd8\xff\x00garbage\xff\xd9")


def test_empty_and_truncated_files_raise_frame_error() -> None:
    with pytest.raises(fr.FrameError, match=r"^empty file \(0 bytes\)$"):
        fr.image_file_frame(b"")
    data = _jpeg(3)
    cut = data[: len(data) * 6 // 10]
    with pytest.raises(fr.FrameError, match=rf"^truncated JPEG \({len(cut)} bytes, no end-of"):
        fr.image_file_frame(cut)
    with pytest.raises(fr.FrameError, match="truncated JPEG"):  # also when it would be cropped
        fr.image_file_frame(cut, crop=(0, 0, 1, 0.5))
    with pytest.raises(fr.FrameError, match="undecodable image"):
        fr.image_file_frame(b"\x89PNG not really")


def _all(n: int, fps: float | None) -> set[int]:
    return set(range(n))


@pytest.mark.parametrize("disposal", [1, 2])
def test_gif_frames_composited_and_counted_by_decoding(tmp_path: Path, disposal: int) -> None:
    path = tmp_path / "movie.gif"
    write_gif(path, 17, disposal=disposal, duration=100)
    clip = fr.decode_gif(path, _all)
    assert clip.n == 17
    assert [decode_frame(clip.frames[i]) for i in range(17)] == [(i, 0) for i in range(17)]
    assert all(f.shape == (48, 64, 3) for f in clip.frames.values())
    assert [clip.times[i] for i in range(3)] == [0.0, 0.1, 0.2]
    some = fr.decode_gif(path, lambda n, fps: set(fr.uniform_indices(0, n - 1)))
    assert sorted(some.frames) == [0, 4, 8, 12, 16]  # only the selected frames are kept


def test_corrupt_gif_raises_frame_error(tmp_path: Path) -> None:
    path = tmp_path / "movie.gif"
    path.write_bytes(b"GIF89a broken")
    with pytest.raises(fr.FrameError, match="undecodable GIF"):
        fr.decode_gif(path, _all)


def _write_video(path: Path, n: int, fps: float = 30.0) -> None:
    import cv2

    fourcc = "MJPG" if path.suffix == ".avi" else "mp4v"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (128, 96))
    assert writer.isOpened()
    for i in range(n):
        writer.write(np.ascontiguousarray(encode_frame(i, 128, 96)[:, :, ::-1]))
    writer.release()


@pytest.mark.parametrize("suffix", [".mp4", ".avi"])
def test_video_keeps_only_selected_frames_in_one_pass(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"clip{suffix}"
    _write_video(path, 50)
    window = lambda n, fps: set(fr.uniform_indices(*fr.window_range(0.5, 1.2, fps, n)))  # noqa: E731
    clip = fr.decode_video(path, window)
    assert (clip.n, clip.fps, clip.passes) == (50, 30.0, 1)
    assert sorted(clip.frames) == [15, 20, 26, 31, 36]
    assert {i: decode_frame(f)[0] for i, f in clip.frames.items()} == {i: i for i in clip.frames}
    assert clip.times[15] == 0.5


def test_video_frame_count_comes_from_decoding(tmp_path: Path) -> None:
    """A header that miscounts (here a hint of 80 or 20 for 50 frames) costs a second pass,
    never a wrong frame: the indices come from the decoded count."""
    path = tmp_path / "clip.avi"
    _write_video(path, 50)
    whole = lambda n, fps: set(fr.uniform_indices(0, n - 1))  # noqa: E731
    for hint in (80, 20):
        clip = fr.decode_video(path, whole, count_hint=hint)
        assert (clip.n, clip.passes) == (50, 2)
        assert sorted(clip.frames) == [0, 12, 25, 37, 49]
        assert {decode_frame(f)[0] for f in clip.frames.values()} == {0, 12, 25, 37, 49}
    assert fr.decode_video(path, whole, count_hint=50).passes == 1


def test_broken_video_raises_frame_error(tmp_path: Path) -> None:
    path = tmp_path / "clip.mp4"
    path.write_bytes(b"\x00\x00\x00\x18ftypmp42 not a video")
    with pytest.raises(fr.FrameError):
        fr.decode_video(path, _all)
    with pytest.raises(FileNotFoundError):
        fr.decode_video(tmp_path / "none.mp4", _all)


def test_encode_jpeg_quality_and_determinism() -> None:
    rgb = encode_frame(1234, 64, 48)
    a, b = fr.encode_jpeg(rgb, 95), fr.encode_jpeg(rgb, 95)
    assert a.data == b.data
    assert decode_jpeg(a.data) == (1234, 0)
    assert len(fr.encode_jpeg(rgb, 20).data) < len(a.data)
