"""DRAMA end to end: scan rules on a hand-written tree, and a build of the synthetic release."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import duckdb
import pytest
from PIL import Image

from tests.conftest import manifest, read_table, rows
from wisead_data.build.pipeline import build
from wisead_data.errors import AnnotationError, RawLayoutError
from wisead_data.frames import uniform_indices
from wisead_data.sources.drama import DramaOptions, DramaSource
from wisead_data.synthetic.drama import write_gif
from wisead_data.synthetic.pixels import decode_jpeg

ESCAPE = "s3_instructionReference 'combined/../../../etc/movie.gif' resolves outside the raw root"
RISK_Q = "What is the potential risk in the current scenario?"
SUGGESTION_Q = "What is the suggested next action?"
URL = "https://s3-us-west-2.amazonaws.com/hrius.scaleapi/data/drama/"


def _write_tree(root: Path, records: list[Any], gifs: dict[str, int]) -> None:
    for folder, n in gifs.items():
        write_gif(root / "combined" / folder / "movie.gif", n)
    root.mkdir(parents=True, exist_ok=True)
    (root / "integrated_output_v2.json").write_text(json.dumps(records))


def _rec(folder: str, frame: str, caption: str, suggestion: str, **kw: Any) -> dict[str, Any]:
    rec = {
        "s3_fileUrl": f"{URL}combined/{folder}/frame_{frame}.png",
        "s3_instructionReference": f"{URL}combined/{folder}/movie.gif",
        "Risk": "Yes",
        "Caption": caption,
        "Suggestions (to the ego car)": suggestion,
        "Intention of Ego-vehicle": "turn left",
        "geometry": [["1.5", "2"], [3, 4], [5, 6], [7, 8]],
    }
    rec.update(kw)
    return rec


def _scan(root: Path, **options: Any) -> list[Any]:
    return sorted(DramaSource().scan(root, DramaOptions(**options)), key=lambda s: s.clip_id)


def test_scan_maps_urls_of_both_folder_forms_to_clips(tmp_path: Path) -> None:
    records = [
        _rec("titan/clip_305_000786", "000786", " A pedestrian on the right. ", "Slow down"),
        _rec("2020-0228-102841/035738", "035738", "A van brakes.", "Yield (to the van)"),
    ]
    _write_tree(tmp_path, records, {})
    scans = _scan(tmp_path)
    assert [s.clip_id for s in scans] == ["2020-0228-102841/035738", "titan/clip_305_000786"]
    titan = scans[1].task
    assert titan.video.path == "combined/titan/clip_305_000786/movie.gif"
    assert [(s.id, s.question, s.answer, s.references, s.template) for s in titan.samples] == [
        (
            "drama/titan/clip_305_000786/risk",
            RISK_Q,
            "A pedestrian on the right.",
            ["A pedestrian on the right."],
            "drama.risk@1",
        ),
        (
            "drama/titan/clip_305_000786/suggestion",
            SUGGESTION_Q,
            "Slow down",
            ["Slow down"],
            "drama.suggestion@1",
        ),
    ]
    meta = titan.samples[0].meta
    assert meta["geometry"] == [[1, 2], [3, 4], [5, 6], [7, 8]]
    assert meta["key_frame"] == "combined/titan/clip_305_000786/frame_000786.png"
    assert meta["Risk"] == "Yes" and meta["Intention of Ego-vehicle"] == "turn left"
    # the parenthetical is kept by default (the paper keeps the original descriptions)
    assert scans[0].task.samples[1].answer == "Yield (to the van)"


def test_urls_of_another_host_or_relative_paths_resolve(tmp_path: Path) -> None:
    mirror = _rec("titan/clip_1_000001", "000001", "A van.", "Yield")
    mirror["s3_fileUrl"] = "https://mirror.example/drama/combined/titan/clip_1_000001/frame.png"
    mirror["s3_instructionReference"] = "combined/titan/clip_1_000001/movie.gif"
    odd = _rec("titan/clip_2_000002", "000002", "A bus.", "Yield")
    odd["s3_fileUrl"] = "https://elsewhere.example/frame_000002.png"
    _write_tree(tmp_path, [mirror, odd], {})
    scans = _scan(tmp_path)
    assert scans[0].task.video.path == "combined/titan/clip_1_000001/movie.gif"
    assert [(r.reason, r.detail) for r in scans[1].rejects] == [
        (
            "bad_record",
            "s3_fileUrl 'https://elsewhere.example/frame_000002.png' has no '/data/drama/' part",
        ),
    ] * 2


def test_scan_options_cut_suggestion_and_drop_no_risk(tmp_path: Path) -> None:
    records = [
        _rec("titan/clip_1_000001", "000001", "A van brakes.", "Yield (to the van)"),
        _rec("titan/clip_2_000002", "000002", "A bike.", "Slow down", Risk="No"),
    ]
    _write_tree(tmp_path, records, {})
    scans = _scan(tmp_path, cut_suggestion=True, drop_no_risk=True)
    assert scans[0].task.samples[1].answer == "Yield"
    assert scans[1].task.samples == [] and scans[1].skipped == {"no_risk": 2}


def test_scan_rejects_each_dirty_record_with_reason_and_detail(tmp_path: Path) -> None:
    no_caption = _rec("titan/clip_3_000003", "000003", "x", "Yield")
    del no_caption["Caption"], no_caption["s3_fileUrl"]
    escape = _rec("titan/clip_4_000004", "000004", "x", "Yield")
    escape["s3_instructionReference"] = f"{URL}combined/../../../etc/movie.gif"
    non_gif = _rec("titan/clip_5_000005", "000005", "A car.", "   ")
    non_gif["s3_instructionReference"] = f"{URL}combined/titan/clip_5_000005/clip.mp4"
    records = [
        no_caption,
        escape,
        non_gif,
        "not a record",
        _rec("a/b", "1", "N/A", "N/A", geometry=[]),
    ]
    _write_tree(tmp_path, records, {})
    scans = _scan(tmp_path)
    rejects = sorted(
        ((r.record, r.task, r.reason, r.detail) for s in scans for r in s.rejects),
    )
    assert rejects == [
        (0, "risk", "bad_record", "missing keys: s3_fileUrl, Caption"),
        (0, "suggestion", "bad_record", "missing keys: s3_fileUrl, Caption"),
        (
            1,
            "risk",
            "path_escape",
            ESCAPE,
        ),
        (
            1,
            "suggestion",
            "path_escape",
            ESCAPE,
        ),
        (2, "suggestion", "no_answer", "Suggestions (to the ego car) is '   '"),
        (3, "risk", "bad_record", "record is a str, not an object"),
        (3, "suggestion", "bad_record", "record is a str, not an object"),
        (4, "risk", "no_answer", "Caption is 'N/A'"),
        (4, "suggestion", "no_answer", "Suggestions (to the ego car) is 'N/A'"),
    ]
    fallback = next(s for s in scans if s.clip_id == "titan/clip_5_000005")
    assert fallback.task.video.path == "combined/titan/clip_5_000005/movie.gif"
    assert [s.task for s in fallback.task.samples] == ["risk"]
    assert sum(s.records for s in scans) == 5
    assert sum(s.candidates for s in scans) == 10


def test_bad_geometry_and_empty_clip_reference_keep_the_samples(tmp_path: Path) -> None:
    bad_box = _rec("titan/clip_8_000008", "000008", "A car.", "Yield", geometry=[["x", "1"]])
    no_ref = _rec("titan/clip_9_000009", "000009", "A bus.", "Slow down")
    no_ref["s3_instructionReference"] = None
    _write_tree(tmp_path, [bad_box, no_ref], {})
    scans = _scan(tmp_path)
    assert [s.rejects for s in scans] == [[], []]
    meta = scans[0].task.samples[0].meta
    assert meta["geometry"] is None
    assert meta["geometry_error"] == "not a list of [x, y] numbers: [['x', '1']]"
    assert scans[1].task.video.path == "combined/titan/clip_9_000009/movie.gif"
    assert [s.answer for s in scans[1].task.samples] == ["A bus.", "Slow down"]


def test_missing_annotations_is_a_layout_error(tmp_path: Path) -> None:
    with pytest.raises(RawLayoutError, match="integrated_output_v2.json at the raw root"):
        list(DramaSource().scan(tmp_path, DramaOptions()))
    (tmp_path / "integrated_output_v2.json").write_text("{not json")
    with pytest.raises(AnnotationError, match="unreadable JSON"):
        list(DramaSource().scan(tmp_path, DramaOptions()))


# ----------------------------------------------------------------------------- built corpus


def _gif_frame_count(path: Path) -> int:
    with Image.open(path) as im:
        return int(im.n_frames)


def test_build_layout_and_accounting(drama_corpus: Path, drama_raw: Path) -> None:
    assert sorted(
        p.relative_to(drama_corpus).as_posix()
        for p in drama_corpus.rglob("*.parquet")
        if "_work" not in p.parts
    ) == [
        "frames/drama/part-00000.parquet",
        "rejects/drama.parquet",
        "samples/drama/train/part-00000.parquet",
    ]
    m = manifest(drama_corpus, "drama")
    records = json.loads((drama_raw / "integrated_output_v2.json").read_text())
    c = m["counts"]
    assert c["records"] == len(records) == 15
    assert c["input"] == 2 * len(records)
    assert c["samples_total"] + c["rejects_total"] + c["skipped_total"] == c["input"]
    assert c["samples"] == {"risk": {"train": 10}, "suggestion": {"train": 9}}
    assert c["rejects"] == {
        "bad_record": 2,
        "corrupt_video": 2,
        "missing_video": 2,
        "no_answer": 3,
        "path_escape": 2,
    }
    # every (record, task) is exactly one sample or one reject
    samples = rows(drama_corpus, "samples", "drama")
    rejects = rows(drama_corpus, "rejects", "drama")
    seen = sorted(
        [(json.loads(s["meta"])["record"], s["task"]) for s in samples]
        + [(r["record"], r["task"]) for r in rejects]
    )
    assert seen == sorted((i, t) for i in range(len(records)) for t in ("risk", "suggestion"))
    assert [t["id"] for t in m["templates"]] == ["drama.risk", "drama.suggestion"]


def test_build_frames_are_the_uniform_gif_frames(drama_corpus: Path, drama_raw: Path) -> None:
    samples = rows(drama_corpus, "samples", "drama")
    frames = {f["frame_id"]: f for f in rows(drama_corpus, "frames", "drama")}
    assert len(frames) == manifest(drama_corpus, "drama")["counts"]["frames"]
    records = json.loads((drama_raw / "integrated_output_v2.json").read_text())
    for s in samples:
        meta = json.loads(s["meta"])
        n = _gif_frame_count(drama_raw / meta["clip"])
        expected = uniform_indices(0, n - 1)
        assert s["frame_ids"] == [f"drama/{s['clip_id']}/{i}" for i in expected]
        assert meta["decoded_frames"] == n
        for fid, index in zip(s["frame_ids"], expected, strict=True):
            frame = frames[fid]  # every frame id resolves
            assert frame["index"] == index and frame["clip_id"] == s["clip_id"]
            assert decode_jpeg(frame["image"]["bytes"]) == (index, 0)  # pixels prove the frame
            assert (frame["width"], frame["height"]) == (64, 48)  # native GIF size
            assert frame["sha256"] == hashlib.sha256(frame["image"]["bytes"]).hexdigest()
            assert frame["image"]["path"] == f"drama/{s['clip_id']}/{index:06d}.jpg"
        rec = records[meta["record"]]
        field = "Caption" if s["task"] == "risk" else "Suggestions (to the ego car)"
        assert s["answer"] == rec[field].strip() and s["references"] == [s["answer"]]
        assert s["question"] == (RISK_Q if s["task"] == "risk" else SUGGESTION_Q)
        assert s["split"] == "train" and s["source"] == "drama"
        assert s["target_point"] is None and s["waypoints"] is None
    by_id = {s["id"]: s for s in samples}
    one = by_id["drama/2020-0302-120000/001000/risk"]  # a 1-frame GIF: the frame repeated
    assert one["frame_ids"] == ["drama/2020-0302-120000/001000/0"] * 5
    long = by_id["drama/2020-0302-120000/002000/risk"]  # 40 frames, 50 ms each
    assert long["frame_times"] == [0.0, 0.5, 1.0, 1.45, 1.95]
    # answers are the release's, only trimmed
    assert by_id["drama/2020-0228-102841/035738/risk"]["answer"] == (
        "The white van in front is braking at the intersection."
    )
    # frames are stored once per clip although two samples use them
    assert len(frames) == len({f for s in samples for f in s["frame_ids"]})


def test_build_rejects_name_the_file(drama_corpus: Path) -> None:
    rejects = {(r["sample_id"], r["reason"]): r for r in rows(drama_corpus, "rejects", "drama")}
    missing = rejects[("drama/2020-0301-090000/000120/risk", "missing_video")]
    assert missing["detail"] == "combined/2020-0301-090000/000120/movie.gif: not found"
    corrupt = rejects[("drama/2020-0301-090000/000480/suggestion", "corrupt_video")]
    assert corrupt["detail"].startswith("combined/2020-0301-090000/000480/movie.gif: undecodable")
    assert str(drama_corpus.parent) not in corrupt["detail"]  # no local absolute paths
    assert {r["input"] for r in rejects.values()} == {"integrated_output_v2.json"}


def test_manifest_matches_files(drama_corpus: Path) -> None:
    import jsonschema
    import pyarrow.parquet as pq

    from wisead_data.schemas import manifest_json_schema

    m = manifest(drama_corpus, "drama")
    jsonschema.validate(m, manifest_json_schema())
    assert {s["table"] for s in m["shards"]} == {"samples", "frames", "rejects"}
    for shard in m["shards"]:
        path = drama_corpus / shard["path"]
        data = path.read_bytes()
        assert len(data) == shard["bytes"]
        assert hashlib.sha256(data).hexdigest() == shard["sha256"]
        assert pq.read_metadata(path).num_rows == shard["rows"]
        if shard["table"] != "rejects":  # each part names the build and shard task that wrote it
            meta = json.loads(pq.read_schema(path).metadata[b"wisead_data"])
            assert meta == {
                "source": "drama",
                "shard": "part-00000",
                "config_hash": m["config_hash"],
                "plan_hash": m["plan_hash"],
            }


def test_duckdb_reads_the_corpus_directly(drama_corpus: Path) -> None:
    glob = (drama_corpus / "samples/drama/*/*.parquet").as_posix()
    got = duckdb.sql(
        f"SELECT task, count(*) FROM read_parquet('{glob}') GROUP BY task ORDER BY task"
    ).fetchall()
    assert got == [("risk", 10), ("suggestion", 9)]
    frames = (drama_corpus / "frames/drama/*.parquet").as_posix()
    unresolved = duckdb.sql(
        f"SELECT count(*) FROM (SELECT unnest(frame_ids) AS f FROM read_parquet('{glob}')) s "
        f"ANTI JOIN read_parquet('{frames}') fr ON s.f = fr.frame_id"
    ).fetchall()
    assert unresolved == [(0,)]


def test_tables_follow_the_schemas(drama_corpus: Path) -> None:
    from wisead_data.resources import resource_dir
    from wisead_data.schemas import TABLES, schema_to_json

    for name, schema in TABLES.items():
        assert read_table(drama_corpus, name, "drama").schema.equals(schema)
        shipped = json.loads((resource_dir("schemas") / f"{name}.arrow.json").read_text())
        assert shipped == {"table": name, "fields": schema_to_json(schema)}


def test_limit_builds_the_first_clips(drama_raw: Path, tmp_path: Path) -> None:
    result = build("drama", drama_raw, tmp_path, limit=3)
    c = result.manifest.counts
    # the first 3 clips in clip-id order: 035738 (2 samples), 035912 (2 no_answer), 000120
    assert (c.records, c.input, c.samples_total, c.rejects_total) == (3, 6, 2, 4)
