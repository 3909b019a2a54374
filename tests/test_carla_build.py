"""CARLA end to end through the build pipeline: rgb_front bytes passed through, rgb_full cropped
to its front view once, frames stored once per route, counts that add up; a missing image
rejected at execution (so restoring it and `retry_rejects` recovers the sample)."""

from __future__ import annotations

import dataclasses
import json
import shutil
from collections import Counter
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from wisead_data.sources.carla import CarlaOptions, CarlaSource
from wisead_data.synthetic.carla import VIEW_H, VIEW_W, make_release, routes, write_route
from wisead_data.synthetic.pixels import decode_jpeg

SEED = 6
MISSING_CLIP = "Town05/routes_town05_long_w7_11_28_18_28_35"  # no rgb_front/0022.jpg
MISSING_SAMPLE = f"carla/{MISSING_CLIP}/0024"


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    from wisead_data.build.pipeline import build

    base = tmp_path_factory.mktemp("carla-build")
    raw, out = base / "raw", base / "corpus"
    make_release(raw, seed=SEED)
    build("carla", raw=raw, out=out, workers=1, options={"stride": 10})
    return raw, out


def _table(folder: Path) -> list[dict]:
    files = sorted(folder.rglob("part-*.parquet"))
    assert files, f"no part-*.parquet under {folder}"
    return [row for f in files for row in pq.read_table(f).to_pylist()]


def _specs() -> dict[str, object]:
    return {r.clip_id: r for r in routes(SEED) if r.in_index}


def test_layout_and_counts(built: tuple[Path, Path]) -> None:
    raw, out = built
    assert sorted(p.name for p in (out / "samples" / "carla").iterdir()) == ["train", "val"]
    scans = list(CarlaSource().scan(raw, CarlaOptions()))
    planned = [s for c in scans if c.task for s in c.task.samples]
    assert MISSING_SAMPLE in {s.id for s in planned}  # planned; the executor rejects it
    expected = [s for s in planned if s.id != MISSING_SAMPLE]
    samples = _table(out / "samples" / "carla")
    assert sorted(s["id"] for s in samples) == sorted(s.id for s in expected)
    assert Counter(s["split"] for s in samples) == Counter(s.split for s in expected)
    assert {s["split"] for s in samples} == {"train", "val"}
    counts = json.loads((out / "manifests" / "carla.json").read_text())["counts"]
    grid = sum(len(range(4, r.n_frames, 10)) for r in _specs().values())
    assert counts["records"] == counts["input"] == grid
    assert (
        counts["input"]
        == counts["samples_total"] + counts["rejects_total"] + counts["skipped_total"]
    )
    # seed-independent structure of the synthetic tree (see synthetic/carla.py)
    assert counts["rejects"] == {"bad_measurements": 1, "missing_frame": 1, "nan_pose": 1}
    assert counts["skipped"] == {"short_horizon": 8}
    assert counts["samples_total"] == 11
    rejects = pq.read_table(out / "rejects" / "carla.parquet").to_pylist()
    assert Counter(r["reason"] for r in rejects) == counts["rejects"]


def test_sample_rows(built: tuple[Path, Path]) -> None:
    raw, out = built
    scans = {c.clip_id: c for c in CarlaSource().scan(raw, CarlaOptions())}
    for row in _table(out / "samples" / "carla"):
        clip = scans[row["clip_id"]]
        (spec,) = [s for s in clip.task.samples if s.id == row["id"]]
        f = spec.record
        assert row["frame_ids"] == [f"carla/{row['clip_id']}/{i}" for i in range(f - 4, f + 1)]
        assert row["frame_times"] == pytest.approx([i / 10 for i in range(f - 4, f + 1)])
        assert (row["question"], row["answer"], row["references"]) == (
            spec.question,
            spec.answer,
            [spec.answer],
        )
        assert row["target_point"] == spec.target_point and row["waypoints"] == spec.waypoints
        assert row["template"] == "carla.planning@1" and row["task"] == "planning"
        meta = json.loads(row["meta"])
        assert meta["frame"] == f and meta["route"] == row["clip_id"]
        assert "nan" not in (row["question"] + row["answer"]).lower()
        assert "-0.0" not in row["question"] + row["answer"]


def test_frames_pass_through_and_crop(built: tuple[Path, Path]) -> None:
    raw, out = built
    frames = _table(out / "frames" / "carla")
    ids = [f["frame_id"] for f in frames]
    assert len(ids) == len(set(ids))  # each frame stored once per route
    samples = _table(out / "samples" / "carla")
    used = {fid for s in samples for fid in s["frame_ids"]}
    assert used == set(ids)
    specs = _specs()
    kinds = Counter()
    for fr in frames:
        route = specs[fr["clip_id"]]
        assert fr["frame_id"] == f"carla/{fr['clip_id']}/{fr['index']}"
        assert fr["time_s"] == pytest.approx(fr["index"] / 10)
        data = fr["image"]["bytes"]
        assert not fr["image"]["path"].startswith("/")
        if route.images == "rgb_front":
            source_file = raw / fr["clip_id"] / "rgb_front" / f"{fr['index']:04d}.jpg"
            assert data == source_file.read_bytes()  # byte for byte
        else:
            assert decode_jpeg(data) == (fr["index"], 0)  # the front view, tag 0
        assert (fr["width"], fr["height"]) == (VIEW_W, VIEW_H)
        kinds[route.images] += 1
    assert kinds["rgb_front"] > 0 and kinds["rgb_full"] > 0


def test_rejects_rows(built: tuple[Path, Path]) -> None:
    raw, out = built
    rows = pq.read_table(out / "rejects" / "carla.parquet").to_pylist()
    by_reason = {r["reason"]: r for r in rows}
    assert by_reason["missing_frame"] == {
        "source": "carla",
        "task": "planning",
        "split": "train",
        "clip_id": MISSING_CLIP,
        "record": 24,
        "input": f"{MISSING_CLIP}/measurements_all.json",
        "sample_id": MISSING_SAMPLE,
        "reason": "missing_frame",
        "detail": f"{MISSING_CLIP}/rgb_front/0022.jpg: file missing",
    }
    assert "measurements/0009.json" in by_reason["bad_measurements"]["detail"]
    assert "gps_y" in by_reason["bad_measurements"]["detail"]
    assert by_reason["nan_pose"]["record"] == 14
    for r in rows:
        assert str(raw) not in r["detail"]


def test_hf_nesting_and_partial_rgb_front(tmp_path: Path) -> None:
    """The HF release: TownXX/<route>/ folders, a bare-name index; one rgb_full route also has
    rgb_front for frames 0-12 only (so its samples mix both)."""
    from wisead_data.build.pipeline import build

    raw, out = tmp_path / "raw", tmp_path / "corpus"
    make_release(raw, seed=SEED)
    specs = routes(SEED)
    for r in specs:
        name = r.clip_id.rsplit("/", 1)[-1]
        town = f"Town{name.split('town')[1][:2]}"
        if r.clip_id != f"{town}/{name}":
            (raw / town).mkdir(exist_ok=True)
            shutil.move(raw / r.clip_id, raw / town / name)
    index = "".join(f"{r.clip_id.rsplit('/', 1)[-1]}/ {r.n_frames}\n" for r in specs if r.in_index)
    (raw / "dataset_index.txt").write_text(index)
    turn = specs[1]  # routes_town03_..., rgb_full
    assert turn.images == "rgb_full"
    write_route(tmp_path / "fronts", dataclasses.replace(turn, images="rgb_front"))
    route_dir = raw / "Town03" / turn.clip_id
    (route_dir / "rgb_front").mkdir()
    for i in range(13):
        name = f"{i:04d}.jpg"
        shutil.copy(
            tmp_path / "fronts" / turn.clip_id / "rgb_front" / name, route_dir / "rgb_front"
        )

    build("carla", raw=raw, out=out, workers=1, options={"stride": 10})
    manifest = json.loads((out / "manifests" / "carla.json").read_text())
    counts = manifest["counts"]
    assert counts["samples_total"] == 11  # as the flat layout (test_layout_and_counts)
    assert counts["rejects"] == {"bad_measurements": 1, "missing_frame": 1, "nan_pose": 1}
    samples = _table(out / "samples" / "carla")
    assert {s["clip_id"] for s in samples} == {
        "Town01/routes_town01_short_w2_11_16_08_27_10",
        "Town02/routes_town02_short_w13_12_01_14_30_00",
        "Town03/routes_town03_long_w12_11_20_10_05_44",
        "Town05/routes_town05_long_w7_11_28_18_28_35",
    }
    frames = [f for f in _table(out / "frames" / "carla") if f["clip_id"].startswith("Town03/")]
    kinds = Counter()
    for fr in frames:
        data = fr["image"]["bytes"]
        if fr["index"] <= 12:
            assert data == (route_dir / "rgb_front" / f"{fr['index']:04d}.jpg").read_bytes()
            kinds["rgb_front"] += 1
        else:
            assert decode_jpeg(data) == (fr["index"], 0)  # rgb_full's front view
            kinds["rgb_full"] += 1
        assert (fr["width"], fr["height"]) == (VIEW_W, VIEW_H)
    assert kinds["rgb_front"] > 0 and kinds["rgb_full"] > 0


def _content(out: Path) -> tuple:
    manifest = json.loads((out / "manifests" / "carla.json").read_text())
    samples = sorted(_table(out / "samples" / "carla"), key=lambda r: r["id"])
    frames = sorted(_table(out / "frames" / "carla"), key=lambda r: r["frame_id"])
    return manifest["shards"], manifest["counts"], manifest["plan_hash"], samples, frames


def test_restored_frame_recovered_by_retry_rejects(tmp_path: Path) -> None:
    """A missing image is not part of the plan: after restoring it, a resume with
    `retry_rejects` is accepted and builds the sample, as a fresh build of the restored tree."""
    from wisead_data.build.pipeline import build

    raw, out = tmp_path / "raw", tmp_path / "corpus"
    make_release(raw, seed=SEED)
    options = {"stride": 10}
    shard_size = 200_000  # about one route per shard task
    first = build("carla", raw, out, workers=1, options=options, shard_size=shard_size)
    assert first.manifest is not None
    assert first.manifest.to_dict()["counts"]["rejects"]["missing_frame"] == 1
    (r,) = [
        r
        for r in pq.read_table(out / "rejects" / "carla.parquet").to_pylist()
        if r["reason"] == "missing_frame"
    ]
    assert (r["sample_id"], r["detail"]) == (
        MISSING_SAMPLE,
        f"{MISSING_CLIP}/rgb_front/0022.jpg: file missing",
    )
    assert MISSING_SAMPLE not in {s["id"] for s in _table(out / "samples" / "carla")}

    folder = raw / MISSING_CLIP / "rgb_front"
    shutil.copy(folder / "0021.jpg", folder / "0022.jpg")  # restored (a neighbour's image)
    again = build("carla", raw, out, workers=1, options=options, shard_size=shard_size)
    assert again.up_to_date  # the plan is unchanged; without retry_rejects nothing reruns
    retried = build(
        "carla", raw, out, workers=1, options=options, shard_size=shard_size, retry_rejects=True
    )
    assert retried.manifest is not None and not retried.up_to_date
    # only the shard task whose execution rejected a sample reruns (scan rejects are in the plan)
    assert (retried.shards_run, retried.shards_reused) == (1, 3)
    counts = retried.manifest.to_dict()["counts"]
    assert counts["rejects"] == {"bad_measurements": 1, "nan_pose": 1}
    assert counts["samples_total"] == 12
    rows = pq.read_table(out / "rejects" / "carla.parquet").to_pylist()
    assert sorted(r["reason"] for r in rows) == ["bad_measurements", "nan_pose"]
    (sample,) = [s for s in _table(out / "samples" / "carla") if s["id"] == MISSING_SAMPLE]
    assert sample["frame_ids"] == [f"carla/{MISSING_CLIP}/{i}" for i in range(20, 25)]

    fresh = tmp_path / "fresh"
    build("carla", raw, fresh, workers=1, options=options, shard_size=shard_size)
    assert _content(out) == _content(fresh)


def test_index_frame_count_disagreeing_with_measurements_is_noted(tmp_path: Path) -> None:
    from wisead_data.build.pipeline import build

    raw = tmp_path / "raw"
    make_release(raw, seed=SEED)
    index = raw / "dataset_index.txt"
    lines = index.read_text().splitlines()
    route, count = lines[0].split()
    lines[0] = f"{route} {int(count) + 40}"
    index.write_text("\n".join(lines) + "\n")
    result = build("carla", raw=raw, out=tmp_path / "out")
    assert result.manifest is not None
    clip = route.rstrip("/")
    assert (
        f"{clip}: dataset_index.txt says {int(count) + 40} frames, the measurements hold "
        f"{count} (the measurements are used)"
    ) in result.manifest.notes
