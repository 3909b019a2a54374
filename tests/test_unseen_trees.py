"""Acceptance tests on raw trees written from DESIGN.md / SOURCES.md alone.

Every raw release here is built inside the test (tmp_path) with small but realistic data:
hand-encoded GIFs (local palettes, transparency, sub-rectangles, disposal 1/2/3), pandas-written
LingoQA parquet files, LMDrive routes under `TownXX/` with a bare-name `dataset_index.txt`.
The real CLI is run as a subprocess; the corpus is read back with pyarrow and DuckDB.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import duckdb
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[1]
S3 = "https://s3-us-west-2.amazonaws.com/hrius.scaleapi/data/drama/"


# --------------------------------------------------------------------------------------------
# helpers
# --------------------------------------------------------------------------------------------


def run_build(source: str, raw: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [
        sys.executable,
        "-m",
        "wisead_data",
        "build",
        source,
        "--raw",
        str(raw),
        "--out",
        str(out),
        "-q",
        *extra,
    ]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=str(REPO), env=env, timeout=180)


def build_ok(source: str, raw: Path, out: Path, *extra: str) -> None:
    res = run_build(source, raw, out, *extra)
    assert res.returncode == 0, f"build failed ({res.returncode}):\n{res.stdout}\n{res.stderr}"


def read_parts(corpus: Path, table: str, source: str) -> list[dict[str, Any]]:
    parts = sorted((corpus / table / source).rglob("*.parquet"))
    assert parts, f"no parquet under {table}/{source}"
    return pa.concat_tables([pq.read_table(p) for p in parts]).to_pylist()


def read_rejects(corpus: Path, source: str) -> list[dict[str, Any]]:
    path = corpus / "rejects" / f"{source}.parquet"
    return pq.read_table(path).to_pylist() if path.exists() else []


def load_manifest(corpus: Path, source: str) -> dict[str, Any]:
    return json.loads((corpus / "manifests" / f"{source}.json").read_text())


def total(v: Any) -> int:
    """Sum of every integer leaf of a (nested) counts entry."""
    if isinstance(v, dict):
        return sum(total(x) for x in v.values())
    if isinstance(v, (list, tuple)):
        return sum(total(x) for x in v)
    return int(v or 0)


def check_counts_add_up(man: dict[str, Any], n_samples: int, n_rejects: int) -> dict[str, Any]:
    c = man["counts"]
    assert total(c["samples"]) == n_samples
    assert total(c["rejects"]) == n_rejects
    skipped = total(c.get("skipped", {}))
    assert total(c["input"]) == n_samples + n_rejects + skipped
    return c


def check_shards(corpus: Path, man: dict[str, Any]) -> None:
    shards = man["shards"]
    assert shards
    on_disk = {
        p.relative_to(corpus).as_posix()
        for t in ("samples", "frames", "rejects")
        for p in (corpus / t).rglob("*.parquet")
    }
    listed = set()
    for s in shards:
        rel = s["path"]
        assert not os.path.isabs(rel), rel
        p = corpus / rel
        assert p.is_file(), rel
        data = p.read_bytes()
        assert s["bytes"] == len(data), rel
        assert s["sha256"] == hashlib.sha256(data).hexdigest(), rel
        assert s["rows"] == pq.ParquetFile(p).metadata.num_rows, rel
        listed.add(Path(rel).as_posix())
    source = man["source"]
    mine = {p for p in on_disk if f"/{source}/" in p or p.endswith(f"/{source}.parquet")}
    assert mine <= listed, f"parquet files missing from the manifest: {sorted(mine - listed)}"


def decode(jpeg: bytes) -> np.ndarray:
    assert jpeg[:2] == b"\xff\xd8", "frame is not JPEG"
    return np.asarray(Image.open(io.BytesIO(jpeg)).convert("RGB"), dtype=np.int32)


def uniform5(a: int, b: int) -> list[int]:
    return [a + math.floor(k * (b - a) / 4 + 0.5) for k in range(5)]


def unresolved_frames_sql(corpus: Path, source: str) -> int:
    sql = f"""
        SELECT count(*) FROM (
            SELECT unnest(frame_ids) AS fid
            FROM read_parquet('{corpus}/samples/{source}/*/*.parquet', hive_partitioning=false)
        ) s LEFT JOIN read_parquet('{corpus}/frames/{source}/*.parquet', hive_partitioning=false) f
        ON s.fid = f.frame_id WHERE f.frame_id IS NULL"""
    return duckdb.sql(sql).fetchall()[0][0]


# --------------------------------------------------------------------------------------------
# a small hand-written GIF89a encoder (so frames carry exactly the features we want)
# --------------------------------------------------------------------------------------------


def _lzw(indices: bytes) -> bytes:
    """Literal-only LZW with min code size 8: a clear code every 250 pixels keeps 9-bit codes."""
    clear, eoi, width = 256, 257, 9
    codes: list[int] = []
    for start in range(0, len(indices), 250):
        codes.append(clear)
        codes.extend(indices[start : start + 250])
    codes.append(eoi)
    acc = nbits = 0
    packed = bytearray()
    for c in codes:
        acc |= c << nbits
        nbits += width
        while nbits >= 8:
            packed.append(acc & 0xFF)
            acc >>= 8
            nbits -= 8
    if nbits:
        packed.append(acc & 0xFF)
    out = bytearray([8])
    for i in range(0, len(packed), 255):
        chunk = packed[i : i + 255]
        out.append(len(chunk))
        out += chunk
    out.append(0)
    return bytes(out)


def _palette(colors: dict[int, tuple[int, int, int]], fill: int = 0) -> bytes:
    pal = bytearray()
    for i in range(256):
        r, g, b = colors.get(i, ((fill + 31 * i) % 256, (fill + 17 * i) % 256, (7 * i) % 256))
        pal += bytes((r, g, b))
    return bytes(pal)


def write_gif(
    path: Path, size: tuple[int, int], global_pal: bytes, frames: list[dict[str, Any]]
) -> None:
    """frames: dicts with pixels (2-D uint8 index array), left, top, disposal, transparent
    (index or None), palette (local 768 bytes or None)."""
    w, h = size
    buf = bytearray(b"GIF89a")
    buf += w.to_bytes(2, "little") + h.to_bytes(2, "little") + bytes((0xF7, 0, 0))
    buf += global_pal
    buf += b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00"
    for fr in frames:
        px = np.asarray(fr["pixels"], dtype=np.uint8)
        fh, fw = px.shape
        trans = fr.get("transparent")
        flags = (fr.get("disposal", 1) << 2) | (1 if trans is not None else 0)
        buf += bytes((0x21, 0xF9, 4, flags)) + (8).to_bytes(2, "little")
        buf += bytes((trans or 0, 0))
        buf += b"\x2c" + fr.get("left", 0).to_bytes(2, "little")
        buf += fr.get("top", 0).to_bytes(2, "little")
        buf += fw.to_bytes(2, "little") + fh.to_bytes(2, "little")
        local = fr.get("palette")
        buf += bytes((0x87 if local is not None else 0,))
        if local is not None:
            buf += local
        buf += _lzw(px.tobytes())
    buf += b"\x3b"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(bytes(buf))


def gray_level(i: int) -> int:
    return 20 + 30 * i


def gif_solid_per_frame_palette(path: Path, size: tuple[int, int], n: int) -> None:
    """Full frames, a different local palette each (the frame's colour at a moving index),
    disposal 2; frame i is solid gray gray_level(i) (frame 0 uses the global palette)."""
    w, h = size
    frames = []
    for i in range(n):
        idx = (37 * i + 5) % 256
        g = gray_level(i)
        pal = _palette({idx: (g, g, g)}, fill=i * 11)
        frames.append(
            {
                "pixels": np.full((h, w), idx, np.uint8),
                "disposal": 2,
                "palette": None if i == 0 else pal,
            }
        )
    write_gif(path, size, _palette({5: (gray_level(0),) * 3}, fill=99), frames)


BAR_ROW = 30
BLOB = (slice(110, 140), slice(0, 40))
BLOB_FRAME = 11


def bar_width(i: int) -> int:
    return 10 * (i + 1)


def gif_bars(path: Path, size: tuple[int, int], n: int) -> None:
    """Frame 0 full: white bar of 10 px on black. Frame i >= 1 is a sub-rectangle
    [0, 10(i+1)) x full height whose columns already white on the canvas are the transparent
    index (palette red), the rest white; disposal 1. Frame BLOB_FRAME also paints a blue blob
    and has disposal 3, so the next frame must restore it away. Odd frames (but BLOB_FRAME)
    draw only their 10 new columns at an offset, with a local palette. Composited frame i:
    white bar of width 10(i+1)."""
    w, h = size
    pal = _palette({0: (0, 0, 0), 1: (255, 255, 255), 2: (255, 0, 0), 3: (0, 0, 255)})
    first = np.zeros((h, w), np.uint8)
    first[:, : bar_width(0)] = 1
    frames: list[dict[str, Any]] = [{"pixels": first, "disposal": 1}]
    for i in range(1, n):
        if i % 2 and i != BLOB_FRAME:
            # only the new columns, at an offset, drawn with a local palette (white = index 9)
            local = _palette({9: (255, 255, 255)}, fill=i)
            frames.append(
                {
                    "pixels": np.full((h, 10), 9, np.uint8),
                    "left": bar_width(i - 1),
                    "disposal": 1,
                    "palette": local,
                }
            )
            continue
        px = np.full((h, bar_width(i)), 1, np.uint8)
        # the canvas holds the previous frame's bar, or the one before it after a disposal 3
        px[:, : bar_width(i - 2 if i - 1 == BLOB_FRAME else i - 1)] = 2
        disposal = 1
        if i == BLOB_FRAME:
            px[BLOB] = 3
            disposal = 3
        frames.append({"pixels": px, "disposal": disposal, "transparent": 2})
    write_gif(path, size, pal, frames)


def measured_bar(img: np.ndarray) -> int:
    return int((img[BAR_ROW].mean(axis=1) > 128).sum())


# --------------------------------------------------------------------------------------------
# 1. DRAMA
# --------------------------------------------------------------------------------------------

RISK_Q = "What is the potential risk in the current scenario?"
SUGG_Q = "What is the suggested next action?"


def _drama_record(
    rel: str | None,
    caption: Any,
    suggestion: Any,
    geometry: Any,
    risk: str = "Yes",
    gif_url: str | None = None,
) -> dict[str, Any]:
    frame = rel.rstrip("/").rsplit("/", 1)[-1].rsplit("_", 1)[-1] if rel else "000000"
    return {
        "s3_fileUrl": f"{S3}{rel}frame_{frame}.png",
        "s3_instructionReference": gif_url or f"{S3}{rel}movie.gif",
        "Risk": risk,
        "Caption": caption,
        "Intention of Ego-vehicle": "go straight",
        "Suggestions (to the ego car)": suggestion,
        "geometry": geometry,
    }


@pytest.fixture(scope="module")
def drama(tmp_path_factory):
    root = tmp_path_factory.mktemp("drama")
    raw = root / "raw"
    raw.mkdir()
    clips = {
        # clip id: (size, n frames, kind)
        "2020-0228-102841/035738": ((320, 180), 7, "solid"),
        "titan/clip_305_000786": ((256, 144), 23, "bars"),
        "2020-0301-090012/000120": ((160, 90), 1, "solid"),
        "titan/clip_12_000045": ((200, 112), 2, "solid"),
    }
    for clip, (size, n, kind) in clips.items():
        gif = raw / "combined" / clip / "movie.gif"
        (gif_bars if kind == "bars" else gif_solid_per_frame_palette)(gif, size, n)
    # the corrupt clip: a truncated GIF
    good = io.BytesIO()
    Image.new("L", (64, 36), 80).save(good, format="GIF")
    bad = raw / "combined" / "titan" / "clip_9_000009" / "movie.gif"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(good.getvalue()[:30])
    # the escaping clip: a valid GIF outside the raw root
    gif_solid_per_frame_palette(root / "outside" / "movie.gif", (64, 36), 3)
    # a folder without a GIF
    (raw / "combined" / "2020-0302-101010" / "000777").mkdir(parents=True)

    cap_a = "  There is a white van  parked on the left side of the road, partially blocking it.\n"
    sugg_b = (
        "\tbe aware or cautious (of the important object, in case it might effect in "
        "future but no direct influence) "
    )
    records = [
        _drama_record(
            "combined/2020-0228-102841/035738/",
            cap_a,
            "Slow down",
            [["612", "301"], ["668.5", "301"], ["668", "452"], ["612", "452"]],
        ),
        _drama_record(
            "combined/titan/clip_305_000786/",
            'A pedestrian in a "gray" sweater is crossing in front of the ego car.',
            sugg_b,
            [[120, 40.5], [180, 40], [180, 95], [120, 95]],
        ),
        _drama_record(
            "combined/2020-0301-090012/000120/", "The traffic light ahead turned red.", "N/A", []
        ),
        _drama_record("combined/titan/clip_12_000045/", "N/A", "(must) Stop", [], risk="No"),
        _drama_record(
            "combined/2020-0302-101010/000777/", "A cyclist on the right.", "Slow down", []
        ),
        _drama_record(
            "combined/titan/clip_9_000009/",
            "A bus ahead.",
            "Follow the vehicle ahead",
            [["1", "2"], ["3", "2"], ["3", "4"], ["1", "4"]],
        ),
        _drama_record("combined/../../outside/", "Escaping record.", "Yield", []),
        ["not", "a", "record"],
    ]
    (raw / "integrated_output_v2.json").write_text(json.dumps(records, indent=1))
    out = root / "corpus"
    build_ok("drama", raw, out)
    return {
        "raw": raw,
        "out": out,
        "records": records,
        "clips": clips,
        "cap_a": cap_a,
        "sugg_b": sugg_b,
    }


def test_drama_own_gifs_decode_as_designed(drama):
    """Guard for the test data itself: PIL composites our GIFs to the intended frames."""
    for clip, (size, n, kind) in drama["clips"].items():
        with Image.open(drama["raw"] / "combined" / clip / "movie.gif") as im:
            assert im.n_frames == n and im.size == size
            for i in range(n):
                im.seek(i)
                rgb = np.asarray(im.convert("RGB"), dtype=np.int32)
                if kind == "bars":
                    assert measured_bar(rgb) == bar_width(i), (clip, i)
                    blob_blue = rgb[BLOB][..., 2].mean() > 200 and rgb[BLOB][..., 0].mean() < 50
                    assert blob_blue == (i == BLOB_FRAME), (clip, i)
                else:
                    assert np.all(rgb == gray_level(i)), (clip, i)


def test_drama_samples(drama):
    out = drama["out"]
    samples = read_parts(out, "samples", "drama")
    frames = {f["frame_id"]: f for f in read_parts(out, "frames", "drama")}
    assert len(samples) == 6
    assert len({s["id"] for s in samples}) == 6
    by = {(s["clip_id"], s["task"]): s for s in samples}
    expected = {
        ("2020-0228-102841/035738", "risk"): drama["cap_a"].strip(),
        ("2020-0228-102841/035738", "suggestion"): "Slow down",
        (
            "titan/clip_305_000786",
            "risk",
        ): 'A pedestrian in a "gray" sweater is crossing in front of the ego car.',
        ("titan/clip_305_000786", "suggestion"): drama["sugg_b"].strip(),
        ("2020-0301-090012/000120", "risk"): "The traffic light ahead turned red.",
        ("titan/clip_12_000045", "suggestion"): "(must) Stop",
    }
    assert set(by) == set(expected)
    boxes = {
        "2020-0228-102841/035738": [[612, 301], [668, 301], [668, 452], [612, 452]],
        "titan/clip_305_000786": [[120, 40], [180, 40], [180, 95], [120, 95]],
        "2020-0301-090012/000120": None,
        "titan/clip_12_000045": None,
    }
    for key, answer in expected.items():
        s = by[key]
        clip, task = key
        assert s["source"] == "drama" and s["split"] == "train"
        assert s["question"] == (RISK_Q if task == "risk" else SUGG_Q)
        assert s["answer"] == answer, key
        assert s["references"] == [answer]
        assert s["template"].startswith(f"drama.{task}@")
        meta = json.loads(s["meta"])
        # the box, parsed with int(float(v)); [] means no box (SOURCES 2.2 quirk 9)
        box_like = [v for v in meta.values() if isinstance(v, list) and len(v) == 4]
        assert box_like == ([boxes[clip]] if boxes[clip] else []), (key, meta)
        (w, h), n, kind = drama["clips"][clip]
        ids = s["frame_ids"]
        assert len(ids) == 5 and all(fid in frames for fid in ids), ids
        idx = [frames[fid]["index"] for fid in ids]
        assert idx == uniform5(0, n - 1), (key, idx)
        for fid, i in zip(ids, idx, strict=True):
            f = frames[fid]
            assert fid.startswith("drama/") and fid.endswith(f"/{i}")
            assert f["clip_id"] == clip
            assert (f["width"], f["height"]) == (w, h)
            img = decode(f["image"]["bytes"])
            assert img.shape == (h, w, 3)
            assert f["sha256"] == hashlib.sha256(f["image"]["bytes"]).hexdigest()
            path = f["image"]["path"]
            assert path is None or not os.path.isabs(path)
            if kind == "bars":
                assert abs(measured_bar(img) - bar_width(i)) <= 2, (fid, measured_bar(img))
                blob = img[BLOB]
                is_blue = blob[..., 2].mean() > 180 and blob[..., 0].mean() < 80
                assert is_blue == (i == BLOB_FRAME), fid
            else:
                assert abs(img.mean() - gray_level(i)) <= 3, (fid, img.mean())
    # frames are stored once: one row per (clip, decoded index) that a sample uses
    used = {fid for s in samples for fid in s["frame_ids"]}
    assert set(frames) == used
    assert unresolved_frames_sql(out, "drama") == 0


def test_drama_rejects_and_manifest(drama):
    out = drama["out"]
    rejects = read_rejects(out, "drama")
    reasons = sorted(r["reason"] for r in rejects)
    assert reasons == sorted(
        ["no_answer"] * 2
        + ["missing_video"] * 2
        + ["corrupt_video"] * 2
        + ["path_escape"] * 2
        + ["bad_record"] * 2
    )
    no_answer = {(r["clip_id"], r["task"]) for r in rejects if r["reason"] == "no_answer"}
    assert no_answer == {
        ("2020-0301-090012/000120", "suggestion"),
        ("titan/clip_12_000045", "risk"),
    }
    for reason, clip in [
        ("missing_video", "2020-0302-101010/000777"),
        ("corrupt_video", "titan/clip_9_000009"),
    ]:
        rows = [r for r in rejects if r["reason"] == reason]
        assert {r["clip_id"] for r in rows} == {clip}
        assert {r["task"] for r in rows} == {"risk", "suggestion"}
    assert {r["record"] for r in rejects if r["reason"] == "bad_record"} == {7}
    assert {r["record"] for r in rejects if r["reason"] == "path_escape"} == {6}
    samples = read_parts(out, "samples", "drama")
    man = load_manifest(out, "drama")
    c = check_counts_add_up(man, len(samples), len(rejects))
    assert len(drama["records"]) * 2 == len(samples) + len(rejects) + total(c.get("skipped", {}))
    assert total(c["records"]) == len(drama["records"])
    check_shards(out, man)
    q = duckdb.sql(
        f"SELECT reason, count(*) FROM read_parquet('{out}/rejects/drama.parquet') "
        "GROUP BY reason ORDER BY reason"
    ).fetchall()
    assert q == [
        ("bad_record", 2),
        ("corrupt_video", 2),
        ("missing_video", 2),
        ("no_answer", 2),
        ("path_escape", 2),
    ]


# --------------------------------------------------------------------------------------------
# 2. LingoQA
# --------------------------------------------------------------------------------------------


def hex32(name: str) -> str:
    return hashlib.md5(name.encode()).hexdigest()


def write_segment_jpegs(
    subset_dir: Path, split: str, seg: str, seed: int, missing: int | None = None
) -> list[str]:
    rng = np.random.default_rng(seed)
    rels = []
    for k in range(5):
        rel = f"images/{split}/{seg}/{k}.jpg"
        rels.append(rel)
        if k == missing:
            continue
        base = np.linspace(0, 255, 640, dtype=np.float32)[None, :, None]
        img = base + rng.normal(0, 25, (360, 640, 3)) + 20 * k
        p = subset_dir / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).save(p, quality=85)
    return rels


QUOTED_Q = (
    'What is the current action and its justification? Answer in the form "action, justification".'
)


@pytest.fixture(scope="module")
def lingoqa(tmp_path_factory):
    root = tmp_path_factory.mktemp("lingoqa")
    raw = root / "raw"
    seg = {name: hex32(name) for name in ("A", "B", "C", "E", "F")}
    qid = {
        name: hex32("q" + name)
        for name in ("a1", "a2", "b1", "b2", "c1", "c2", "g1", "e1", "e2", "f1", "f2")
    }
    imgs = {
        "A": write_segment_jpegs(raw / "action", "train", seg["A"], 1),
        "B": write_segment_jpegs(raw / "action", "train", seg["B"], 2, missing=2),
        "C": write_segment_jpegs(raw / "scenery", "train", seg["C"], 3),
        "E": write_segment_jpegs(raw / "evaluation", "val", seg["E"], 4),
        "F": write_segment_jpegs(raw / "evaluation", "val", seg["F"], 5),
    }
    # a segment whose `images` climb out of the raw root (the files exist out there)
    seg["G"] = hex32("G")
    outside = write_segment_jpegs(root / "outside", "train", seg["G"], 6)
    imgs["G"] = [f"../../outside/{p}" for p in outside]

    def row(q: str, s: str, question: str, answer: str) -> dict[str, Any]:
        return {
            "question_id": qid[q],
            "segment_id": seg[s],
            "images": imgs[s],
            "question": question,
            "answer": answer,
        }

    action = [
        row("a1", "A", QUOTED_Q, "Slowing down, because the traffic light ahead is red."),
        row("a2", "A", "Is the ego vehicle moving?", "Yes, slowly."),
        row("b1", "B", "Why is the car braking?", "Because a pedestrian is crossing."),
        row("b2", "B", "What should the driver do next?", "Wait for the pedestrian."),
    ]
    scenery = [
        row("c1", "C", "Is there a traffic light? If yes, what color is displayed?", "Yes, green."),
        row("c2", "C", "How many pedestrians can be seen?", "None."),
        row("g1", "G", "Is it raining?", "No."),
    ]
    val = [
        row("e1", "E", QUOTED_Q, "Driving straight, because the road is clear."),
        row("e2", "E", "How many pedestrians can be seen?", "None."),
        row("f1", "F", "Is there a traffic light? If yes, what color is displayed?", "Yes, green."),
        row("e1", "E", QUOTED_Q, "Keeping lane, as there are no obstacles ahead."),
        row("e2", "E", "How many pedestrians can be seen?", "There are no pedestrians."),
        row(
            "f1",
            "F",
            "Is there a traffic light? If yes, what color is displayed?",
            "Yes, a temporary traffic light. It is showing green.",
        ),
        row("f2", "F", "Is the road wet?", "No."),
        row("f2", "F", "Is the road wet?", "No, it is dry."),
    ]
    pd.DataFrame(action).to_parquet(raw / "action" / "train.parquet")
    pd.DataFrame(scenery).to_parquet(raw / "scenery" / "train.parquet")
    vdf = pd.DataFrame(val)
    vdf.index = [913, 17, 402, 5, 88, 640, 71, 300]
    vdf.to_parquet(raw / "evaluation" / "val.parquet")
    assert "__index_level_0__" in pq.read_schema(raw / "evaluation" / "val.parquet").names
    out = root / "corpus"
    build_ok("lingoqa", raw, out)
    return {
        "raw": raw,
        "out": out,
        "seg": seg,
        "qid": qid,
        "val": val,
        "action": action,
        "scenery": scenery,
    }


def test_lingoqa_samples(lingoqa):
    out, raw, seg = lingoqa["out"], lingoqa["raw"], lingoqa["seg"]
    samples = read_parts(out, "samples", "lingoqa")
    frames = {f["frame_id"]: f for f in read_parts(out, "frames", "lingoqa")}
    assert len({s["id"] for s in samples}) == len(samples)
    evals = [s for s in samples if s["task"] == "eval"]
    train = [s for s in samples if s["task"] != "eval"]
    # one eval sample per question_id, references in file order, answer = first
    assert len(evals) == 4
    by_q: dict[str, list[str]] = {}
    for r in lingoqa["val"]:
        by_q.setdefault((r["segment_id"], r["question"]), []).append(r["answer"])
    got = {}
    for s in evals:
        assert s["split"] == "val" and s["source"] == "lingoqa"
        key = next(k for k in by_q if k[0] in s["clip_id"] and k[1] == s["question"])
        got[key] = s
        assert s["references"] == by_q[key]
        assert s["answer"] == by_q[key][0]
    assert set(got) == set(by_q)
    assert any(s["question"] == QUOTED_Q for s in evals)
    # train: action + scenery, one per row, B rejected
    expect_train = {
        (r["segment_id"], r["question"], r["answer"], task)
        for task, rows_ in (("action", lingoqa["action"]), ("scenery", lingoqa["scenery"]))
        for r in rows_
        if r["segment_id"] not in (seg["B"], seg["G"])
    }
    got_train = set()
    for s in train:
        assert s["split"] == "train"
        assert s["references"] == [s["answer"]]
        sid = next(v for v in seg.values() if v in s["clip_id"])
        got_train.add((sid, s["question"], s["answer"], s["task"]))
    assert got_train == expect_train
    # frames: byte-identical, 0..4 in order, stored once per segment
    subset_of = {
        "A": ("action", "train"),
        "C": ("scenery", "train"),
        "E": ("evaluation", "val"),
        "F": ("evaluation", "val"),
    }
    for s in samples:
        name = next(n for n, v in seg.items() if v in s["clip_id"])
        subset, split = subset_of[name]
        assert len(s["frame_ids"]) == 5
        for k, fid in enumerate(s["frame_ids"]):
            f = frames[fid]
            src = raw / subset / "images" / split / seg[name] / f"{k}.jpg"
            assert f["index"] == k
            assert f["image"]["bytes"] == src.read_bytes(), fid
            assert (f["width"], f["height"]) == (640, 360)
            assert f["sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    for name in ("A", "C", "E", "F"):
        rows_ = [f for f in frames.values() if seg[name] in f["clip_id"]]
        assert sorted(f["index"] for f in rows_) == [0, 1, 2, 3, 4], name
    assert not [f for f in frames.values() if seg["B"] in f["clip_id"] or seg["G"] in f["clip_id"]]
    assert unresolved_frames_sql(out, "lingoqa") == 0
    q = duckdb.sql(
        f"SELECT task, split, count(*) FROM read_parquet('{out}/samples/lingoqa/*/*.parquet', "
        "hive_partitioning=false) GROUP BY ALL ORDER BY ALL"
    ).fetchall()
    assert q == [("action", "train", 2), ("eval", "val", 4), ("scenery", "train", 2)]


def test_lingoqa_missing_frame_and_manifest(lingoqa):
    out, seg = lingoqa["out"], lingoqa["seg"]
    rejects = read_rejects(out, "lingoqa")
    assert len(rejects) == 3
    escape = [r for r in rejects if r["reason"] == "path_escape"]
    assert len(escape) == 1 and seg["G"] in escape[0]["clip_id"]
    assert escape[0]["task"] == "scenery"
    for r in rejects:
        if r is escape[0]:
            continue
        assert r["reason"] == "missing_frame"
        assert seg["B"] in r["clip_id"]
        assert r["task"] == "action"
        assert "2.jpg" in r["detail"]
    samples = read_parts(out, "samples", "lingoqa")
    man = load_manifest(out, "lingoqa")
    check_counts_add_up(man, len(samples), len(rejects))
    check_shards(out, man)


def test_lingoqa_parquet_without_answer_is_one_line_error(tmp_path):
    raw = tmp_path / "raw"
    seg = hex32("Z")
    imgs = write_segment_jpegs(raw / "action", "train", seg, 9)
    pd.DataFrame(
        [
            {
                "question_id": hex32("qz"),
                "segment_id": seg,
                "images": imgs,
                "question": "Is the ego vehicle moving?",
            }
        ]
    ).to_parquet(raw / "action" / "train.parquet")
    res = run_build("lingoqa", raw, tmp_path / "corpus", "--subsets", "action")
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert "answer" in lines[0]
    assert "train.parquet" in lines[0] and "action" in lines[0]
    assert "Traceback" not in res.stderr + res.stdout
    assert not (tmp_path / "corpus" / "manifests" / "lingoqa.json").exists()


# --------------------------------------------------------------------------------------------
# 3. CARLA (LMDrive)
# --------------------------------------------------------------------------------------------

ROUTE_STRAIGHT = "routes_town01_short_w2_11_16_08_27_10"
ROUTE_TURN = "routes_town03_long_w12_03_05_10_20_30"
ROUTE_UNLISTED = "routes_town02_short_w3_11_17_09_00_00"
N_STRAIGHT, N_TURN = 50, 40
NAN_FRAMES = range(0, 6)
FRONT = (220, 40, 40)
QUARTERS = [FRONT, (40, 220, 40), (40, 40, 220), (128, 128, 128)]


def straight_measurements() -> list[dict[str, Any]]:
    """North at 5 m/s (0.5 m per 10 Hz frame), theta 0 (NaN at first), tiny lateral jitter."""
    ms = []
    for i in range(N_STRAIGHT):
        gx, gy = 100.0 + 0.5 * i, 50.0 - 0.01 * (i % 3)
        ms.append(
            {
                "gps_x": gx,
                "gps_y": gy,
                "x": gy,
                "y": -gx,
                "theta": float("nan") if i in NAN_FRAMES else 0.0,
                "speed": 5.0,
                "target_speed": 5.0,
                "x_command": 125.0,
                "y_command": 50.3,
                "far_node_x": 125.0,
                "far_node_y": 50.3,
                "near_node_x": gx + 5,
                "near_node_y": 50.0,
                "command": 4,
                "brake": False,
                "should_brake": 0,
                "weather_id": 2,
            }
        )
    return ms


def turn_measurements() -> list[dict[str, Any]]:
    """Right turn: radius 20 m at 5 m/s, theta = 0.25 t (clockwise from north)."""
    ms = []
    for i in range(N_TURN):
        th = 0.25 * i / 10
        gx, gy = 200.0 + 20 * math.sin(th), -30.0 + 20 * (1 - math.cos(th))
        ms.append(
            {
                "gps_x": gx,
                "gps_y": gy,
                "x": gy,
                "y": -gx,
                "theta": th,
                "speed": 5.0,
                "target_speed": 5.0,
                "x_command": 214.7,
                "y_command": -13.2,
                "far_node_x": 214.7,
                "far_node_y": -13.2,
                "near_node_x": gx,
                "near_node_y": gy,
                "command": 2,
                "brake": False,
                "should_brake": 0,
                "weather_id": 12,
            }
        )
    return ms


def to_text(e: tuple[float, float], th: float, p: tuple[float, float]) -> tuple[float, float]:
    dx, dy = p[0] - e[0], p[1] - e[1]
    xl = -math.sin(th) * dx + math.cos(th) * dy
    yl = -(math.cos(th) * dx + math.sin(th) * dy)
    for v in (xl, yl):  # keep our data away from rounding ties
        assert abs(abs(v * 10) % 1 - 0.5) > 1e-3, v
    return float(np.around(xl, 1)) + 0.0, -float(np.around(yl, 1)) + 0.0


def expected_carla(ms: list[dict[str, Any]], f: int) -> tuple[str, str, list, list]:
    e = (ms[f]["gps_x"], ms[f]["gps_y"])
    th = ms[f]["theta"]
    tgt = to_text(e, th, (ms[f]["far_node_x"], ms[f]["far_node_y"]))
    wps = [to_text(e, th, (ms[f + 5 * k]["gps_x"], ms[f + 5 * k]["gps_y"])) for k in range(1, 6)]

    def fmt(p: tuple[float, float]) -> str:
        return f"({p[0]:.1f}, {p[1]:.1f})"

    q = f"Your target waypoint is {fmt(tgt)}, what are the next five passing waypoints?"
    a = "The next five passing waypoints are " + ", ".join(fmt(p) for p in wps) + "."
    return q, a, list(tgt), [list(p) for p in wps]


def front_color(i: int) -> tuple[int, int, int]:
    return (FRONT[0], FRONT[1] + 5 * i, FRONT[2])


@pytest.fixture(scope="module")
def carla(tmp_path_factory):
    root = tmp_path_factory.mktemp("carla")
    raw = root / "raw"
    r1 = raw / "Town01" / ROUTE_STRAIGHT
    r2 = raw / "Town03" / ROUTE_TURN
    ms1, ms2 = straight_measurements(), turn_measurements()
    (r1 / "rgb_front").mkdir(parents=True)
    text = json.dumps(ms1)  # Python's json writes the bare NaN token
    assert "NaN" in text
    (r1 / "measurements_all.json").write_text(text)
    rng = np.random.default_rng(7)
    for i in range(N_STRAIGHT):
        img = rng.integers(0, 256, (600, 800, 3), dtype=np.uint8)
        img[:, : 10 * (i + 1)] = 255
        Image.fromarray(img).save(r1 / "rgb_front" / f"{i:04d}.jpg", quality=90)
    (r2 / "measurements").mkdir(parents=True)
    (r2 / "rgb_full").mkdir()
    for i in range(N_TURN):
        (r2 / "measurements" / f"{i:04d}.json").write_text(json.dumps(ms2[i]))
        img = np.zeros((2400, 800, 3), np.uint8)
        for q, col in enumerate(QUARTERS):
            img[600 * q : 600 * (q + 1)] = front_color(i) if q == 0 else col
        Image.fromarray(img).save(r2 / "rgb_full" / f"{i:04d}.jpg", quality=95)
    # a complete route that the (authoritative) index does not list: never built nor counted
    r3 = raw / "Town02" / ROUTE_UNLISTED
    (r3 / "rgb_front").mkdir(parents=True)
    (r3 / "measurements_all.json").write_text(json.dumps(straight_measurements()))
    for i in range(N_STRAIGHT):
        Image.new("RGB", (800, 600), (9, 9, 9)).save(r3 / "rgb_front" / f"{i:04d}.jpg")
    (raw / "dataset_index.txt").write_text(
        f"{ROUTE_STRAIGHT}/ {N_STRAIGHT}\n{ROUTE_TURN}/ {N_TURN}\n"
    )
    out = root / "corpus"
    build_ok("carla", raw, out)
    out2 = root / "corpus-2w"
    build_ok("carla", raw, out2, "--workers", "2", "--shard-size", "100KB")
    return {
        "raw": raw,
        "out": out,
        "out2": out2,
        "ms": {ROUTE_STRAIGHT: ms1, ROUTE_TURN: ms2},
        "dirs": {ROUTE_STRAIGHT: r1, ROUTE_TURN: r2},
    }


def _route_of(s: dict[str, Any]) -> str:
    return next(r for r in (ROUTE_STRAIGHT, ROUTE_TURN) if r in s["clip_id"])


def test_carla_samples(carla):
    out = carla["out"]
    samples = read_parts(out, "samples", "carla")
    frames = {f["frame_id"]: f for f in read_parts(out, "frames", "carla")}
    positions: dict[str, list[int]] = {ROUTE_STRAIGHT: [], ROUTE_TURN: []}
    for s in samples:
        route = _route_of(s)
        ms = carla["ms"][route]
        idx = [frames[fid]["index"] for fid in s["frame_ids"]]
        f = idx[-1]
        positions[route].append(f)
        assert idx == list(range(f - 4, f + 1))
        assert s["split"] == ("val" if route == ROUTE_TURN else "train")
        assert s["task"] == "planning" and s["source"] == "carla"
        q, a, tgt, wps = expected_carla(ms, f)
        assert s["question"] == q
        assert s["answer"] == a
        assert s["references"] == [a]
        assert s["target_point"] == pytest.approx(tgt)
        assert [v for p in s["waypoints"] for v in p] == pytest.approx([v for p in wps for v in p])
        if route == ROUTE_TURN:
            assert wps[-1][0] > 0 and wps[-2][0] > 0  # right turn: later waypoints x > 0
    # f = 4, 14, 24, ... with f + 25 <= last frame; f = 4 of the straight route has NaN theta
    assert sorted(positions[ROUTE_STRAIGHT]) == [14, 24]
    assert sorted(positions[ROUTE_TURN]) == [4, 14]
    straight_14 = next(
        s
        for s in samples
        if _route_of(s) == ROUTE_STRAIGHT and frames[s["frame_ids"][-1]]["index"] == 14
    )
    assert straight_14["answer"] == (
        "The next five passing waypoints are (0.0, 2.5), (0.0, 5.0), "
        "(0.0, 7.5), (0.0, 10.0), (0.0, 12.5)."
    )
    assert straight_14["question"] == (
        "Your target waypoint is (0.3, 18.0), what are the next five passing waypoints?"
    )
    # frames: rgb_front byte for byte; rgb_full cropped to the front quarter
    for fid, f in frames.items():
        route = next(r for r in (ROUTE_STRAIGHT, ROUTE_TURN) if r in f["clip_id"])
        i = f["index"]
        data = f["image"]["bytes"]
        assert (f["width"], f["height"]) == (800, 600)
        assert f["sha256"] == hashlib.sha256(data).hexdigest()
        if route == ROUTE_STRAIGHT:
            src = carla["dirs"][route] / "rgb_front" / f"{i:04d}.jpg"
            assert data == src.read_bytes(), fid
        else:
            img = decode(data)
            assert img.shape == (600, 800, 3)
            mean = img[:560].reshape(-1, 3).mean(axis=0)
            assert np.abs(mean - np.array(front_color(i))).max() <= 3, (fid, mean)
            assert np.abs(img[580].mean(axis=0) - np.array(front_color(i))).max() <= 8
    used = {fid for s in samples for fid in s["frame_ids"]}
    assert set(frames) == used
    expect_frames = {(ROUTE_STRAIGHT, i) for f in (14, 24) for i in range(f - 4, f + 1)}
    expect_frames |= {(ROUTE_TURN, i) for f in (4, 14) for i in range(f - 4, f + 1)}
    got_frames = {
        (next(r for r in (ROUTE_STRAIGHT, ROUTE_TURN) if r in f["clip_id"]), f["index"])
        for f in frames.values()
    }
    assert got_frames == expect_frames and len(frames) == len(expect_frames)
    assert unresolved_frames_sql(out, "carla") == 0
    q = duckdb.sql(
        f"SELECT split, count(*) FROM read_parquet('{out}/samples/carla/*/*.parquet', "
        "hive_partitioning=false) GROUP BY ALL ORDER BY ALL"
    ).fetchall()
    assert q == [("train", 2), ("val", 2)]


def test_carla_rejects_and_manifest(carla):
    out = carla["out"]
    rejects = read_rejects(out, "carla")
    assert len(rejects) == 1
    r = rejects[0]
    assert r["reason"] == "nan_pose"
    assert ROUTE_STRAIGHT in r["clip_id"]
    assert r["split"] == "train"
    samples = read_parts(out, "samples", "carla")
    man = load_manifest(out, "carla")
    c = check_counts_add_up(man, len(samples), len(rejects))
    # positions 4, 14, ... past the horizon: 34, 44 (50 frames) and 24, 34 (40 frames)
    assert c.get("skipped", {}) == {"short_horizon": 4}
    check_shards(out, man)
    all_rows = read_parts(out, "samples", "carla") + read_parts(out, "frames", "carla")
    assert not [r for r in all_rows if ROUTE_UNLISTED in r["clip_id"]]


def test_carla_two_workers_small_shards_same_content(carla):
    out, out2 = carla["out"], carla["out2"]
    man2 = load_manifest(out2, "carla")
    check_shards(out2, man2)
    assert len([s for s in man2["shards"] if s["table"] == "frames"]) > 1

    def content(corpus: Path) -> tuple:
        samples = sorted(read_parts(corpus, "samples", "carla"), key=lambda r: r["id"])
        frames = sorted(
            (f["frame_id"], f["sha256"], hashlib.sha256(f["image"]["bytes"]).hexdigest())
            for f in read_parts(corpus, "frames", "carla")
        )
        return samples, frames

    assert content(out) == content(out2)
    assert load_manifest(out, "carla")["counts"] == man2["counts"]
