"""LingoQA end to end through the build pipeline: frames byte-identical, stored once per segment."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from wisead_data.build import pipeline
from wisead_data.synthetic.lingoqa import make_release
from wisead_data.synthetic.pixels import decode_jpeg


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("lingoqa-build")
    raw, out = base / "raw", base / "corpus"
    make_release(raw, seed=5)
    pipeline.build("lingoqa", raw=raw, out=out, workers=1)
    return raw, out


def _table(folder: Path) -> list[dict]:
    files = sorted(folder.rglob("part-*.parquet"))
    assert files, f"no part-*.parquet under {folder}"
    return [row for f in files for row in pq.read_table(f).to_pylist()]


def _raw_frame(raw: Path, clip_id: str, index: int) -> Path:
    subset, segment = clip_id.split("/")
    split = "val" if subset == "evaluation" else "train"
    return raw / subset / "images" / split / segment / f"{index}.jpg"


def _missing_clip(raw: Path) -> str:
    found = [
        f"action/{p.name}"
        for p in sorted((raw / "action/images/train").iterdir())
        if not (p / "3.jpg").exists()
    ]
    assert len(found) == 1
    return found[0]


def test_layout_and_counts(built: tuple[Path, Path]) -> None:
    raw, out = built
    assert sorted(p.name for p in (out / "samples" / "lingoqa").iterdir()) == ["train", "val"]
    samples = _table(out / "samples" / "lingoqa")
    assert Counter((s["task"], s["split"]) for s in samples) == {
        ("action", "train"): 3,  # 7 rows - path_escape - no_answer - 2 missing_frame
        ("scenery", "train"): 4,  # 6 rows - no_question - bad_record
        ("eval", "val"): 5,  # 6 question ids - no_answer
    }
    manifest = json.loads((out / "manifests" / "lingoqa.json").read_text())
    counts = manifest["counts"]
    assert counts["records"] == 7 + 6 + 12
    assert counts["input"] == 7 + 6 + 6
    assert counts["samples_total"] == 12
    assert counts["rejects"] == {
        "bad_record": 1,
        "missing_frame": 2,
        "no_answer": 2,
        "no_question": 1,
        "path_escape": 1,
    }
    assert counts["input"] == counts["samples_total"] + counts["rejects_total"]
    assert counts["frames"] == 8 * 5
    assert {t["id"] for t in manifest["templates"]} == {
        "lingoqa.action",
        "lingoqa.scenery",
        "lingoqa.eval",
    }


def test_frames_byte_identical_and_once_per_segment(built: tuple[Path, Path]) -> None:
    raw, out = built
    frames = _table(out / "frames" / "lingoqa")
    ids = [f["frame_id"] for f in frames]
    assert len(ids) == len(set(ids)) == 40
    numbers: dict[str, set[int]] = {}
    for f in frames:
        clip, k = f["clip_id"], f["index"]
        assert f["frame_id"] == f"lingoqa/{clip}/{k}"
        assert f["time_s"] == float(k)
        data = f["image"]["bytes"]
        assert data == _raw_frame(raw, clip, k).read_bytes()  # copied, not re-encoded
        assert (f["width"], f["height"]) == (64, 48)
        assert not Path(f["image"]["path"]).is_absolute()
        number, _ = decode_jpeg(data)
        assert number % 10 == k
        numbers.setdefault(clip, set()).add(number // 10)
    assert all(len(v) == 1 for v in numbers.values())  # one source segment per clip
    assert len({next(iter(v)) for v in numbers.values()}) == 8  # distinct segments
    assert Counter(f["clip_id"] for f in frames) == {c: 5 for c in numbers}


def test_samples_point_at_their_frames(built: tuple[Path, Path]) -> None:
    raw, out = built
    samples = _table(out / "samples" / "lingoqa")
    frame_ids = {f["frame_id"] for f in _table(out / "frames" / "lingoqa")}
    for s in samples:
        assert s["source"] == "lingoqa"
        assert s["frame_ids"] == [f"lingoqa/{s['clip_id']}/{k}" for k in range(5)]
        assert set(s["frame_ids"]) <= frame_ids
        assert s["frame_times"] == [0.0, 1.0, 2.0, 3.0, 4.0]
        assert s["answer"] == s["references"][0]
        assert s["answer"] == s["answer"].strip() and s["question"] == s["question"].strip()
        meta = json.loads(s["meta"])
        assert s["id"] == f"lingoqa/{meta['subset']}/{meta['question_id']}" or s["id"].startswith(
            f"lingoqa/{meta['subset']}/{meta['question_id']}-"
        )
    light = [s for s in samples if s["task"] == "eval" and s["question"].startswith("Is there")]
    assert [s["references"] for s in light] == [
        ["Yes, green.", "Yes, a temporary traffic light. It is showing green."]
    ]
    quoted = [s for s in samples if '"action, justification"' in s["question"]]
    assert {s["task"] for s in quoted} == {"action", "eval"}


def test_missing_frame_rejects_every_sample_of_its_segment(built: tuple[Path, Path]) -> None:
    raw, out = built
    clip = _missing_clip(raw)
    rejects = pq.read_table(out / "rejects" / "lingoqa.parquet").to_pylist()
    missing = [r for r in rejects if r["reason"] == "missing_frame"]
    assert len(missing) == 2 and {r["clip_id"] for r in missing} == {clip}
    assert len({r["sample_id"] for r in missing}) == 2
    assert all("3.jpg" in r["detail"] and r["input"] == "action/train.parquet" for r in missing)
    assert {r["record"] for r in missing} == {2, 3}
    assert not [s for s in _table(out / "samples" / "lingoqa") if s["clip_id"] == clip]
    assert not [f for f in _table(out / "frames" / "lingoqa") if f["clip_id"] == clip]
    escape = [r for r in rejects if r["reason"] == "path_escape"]
    assert len(escape) == 1 and "../../secret/2.jpg" in escape[0]["detail"]
    assert {r["source"] for r in rejects} == {"lingoqa"}


def test_duckdb_query(built: tuple[Path, Path]) -> None:
    import duckdb

    _, out = built
    glob = str(out / "samples" / "lingoqa" / "*" / "*.parquet")
    rows = duckdb.sql(
        f"SELECT split, task, count(*) AS n, min(len(frame_ids)) AS nf "
        f"FROM read_parquet('{glob}') GROUP BY ALL ORDER BY split, task"
    ).fetchall()
    assert rows == [("train", "action", 3, 5), ("train", "scenery", 4, 5), ("val", "eval", 5, 5)]
    refs = duckdb.sql(
        f"SELECT len(\"references\") AS r, count(*) FROM read_parquet('{glob}') "
        "WHERE split = 'val' GROUP BY r ORDER BY r"
    ).fetchall()
    assert refs == [(1, 1), (2, 4)]


def test_rebuild_is_identical(built: tuple[Path, Path], tmp_path: Path) -> None:
    raw, out = built
    again = tmp_path / "corpus"
    pipeline.build("lingoqa", raw=raw, out=again, workers=2)
    for rel in ("samples/lingoqa", "frames/lingoqa"):
        a = sorted(
            (r["id"] if "id" in r else r["frame_id"], r.get("sha256")) for r in _table(out / rel)
        )
        b = sorted(
            (r["id"] if "id" in r else r["frame_id"], r.get("sha256")) for r in _table(again / rel)
        )
        assert a == b


def test_empty_and_truncated_frames_reject_their_segments(tmp_path: Path) -> None:
    """A partial unzip leaves 0-byte or cut JPEGs: each rejects its segment, never a crash."""
    raw, out = tmp_path / "raw", tmp_path / "corpus"
    make_release(raw, seed=5)
    segments = sorted(p for p in (raw / "scenery/images/train").iterdir())
    empty, cut = segments[0] / "1.jpg", segments[1] / "4.jpg"
    empty.write_bytes(b"")
    cut.write_bytes(cut.read_bytes()[:300])
    pipeline.build("lingoqa", raw=raw, out=out, workers=1)
    rejects = pq.read_table(out / "rejects" / "lingoqa.parquet").to_pylist()
    details = {r["clip_id"]: r["detail"] for r in rejects if r["reason"] == "missing_frame"}
    rel = lambda p: p.relative_to(raw).as_posix()  # noqa: E731
    assert details[f"scenery/{segments[0].name}"] == f"{rel(empty)}: empty file (0 bytes)"
    assert details[f"scenery/{segments[1].name}"] == (
        f"{rel(cut)}: truncated JPEG (300 bytes, no end-of-image marker)"
    )
    frames = _table(out / "frames" / "lingoqa")
    assert not {f["clip_id"] for f in frames} & set(details)
