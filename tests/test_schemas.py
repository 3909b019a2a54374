"""Every file the demo writes, for every source, against the schemas in `schemas/`."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jsonschema
import pyarrow.parquet as pq
import pytest

from wisead_data.schemas import TABLES, manifest_json_schema
from wisead_data.synthetic import generator_names
from wisead_data.synthetic.demo import run_demo


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("demo")
    run_demo(out)
    return out


def test_every_source_has_a_valid_manifest_matching_its_files(demo: Path) -> None:
    schema = manifest_json_schema()
    for source in generator_names():
        m = json.loads((demo / "manifests" / f"{source}.json").read_text())
        jsonschema.validate(m, schema)
        c = m["counts"]
        assert c["input"] == c["samples_total"] + c["rejects_total"] + c["skipped_total"]
        listed = {s["path"] for s in m["shards"]}
        on_disk = {
            p.relative_to(demo).as_posix()
            for table in ("samples", "frames")
            for p in (demo / table / source).rglob("*.parquet")
        } | {f"rejects/{source}.parquet"}
        assert listed == on_disk  # no stray part, no missing part
        for shard in m["shards"]:
            data = (demo / shard["path"]).read_bytes()
            assert (len(data), hashlib.sha256(data).hexdigest()) == (
                shard["bytes"],
                shard["sha256"],
            )
            assert pq.read_metadata(demo / shard["path"]).num_rows == shard["rows"]
            assert pq.read_schema(demo / shard["path"]).equals(TABLES[shard["table"]])
            if shard["table"] == "samples":
                assert (
                    shard["path"]
                    == f"samples/{source}/{shard['split']}/" + Path(shard["path"]).name
                )


def test_samples_frames_resolve_and_paths_are_portable(demo: Path) -> None:
    for source in generator_names():
        m = json.loads((demo / "manifests" / f"{source}.json").read_text())
        frames = {}
        for s in m["shards"]:
            if s["table"] == "frames":
                for row in pq.read_table(demo / s["path"]).to_pylist():
                    frames[row["frame_id"]] = row
        assert len(frames) == m["counts"]["frames"]
        used = set()
        for s in m["shards"]:
            if s["table"] != "samples":
                continue
            for row in pq.read_table(demo / s["path"]).to_pylist():
                assert len(row["frame_ids"]) == 5
                assert all(f in frames for f in row["frame_ids"])
                indices = [frames[f]["index"] for f in row["frame_ids"]]
                assert indices == sorted(indices)  # temporal order, oldest first
                assert row["answer"] == row["references"][0]
                assert row["template"].split("@")[0] in {t["id"] for t in m["templates"]}
                json.loads(row["meta"])
                used.update(row["frame_ids"])
        assert used == set(frames)  # no orphan frame
        for frame in frames.values():
            path = frame["image"]["path"]
            assert not path.startswith("/") and ".." not in path and str(demo) not in path
            assert frame["image"]["bytes"][:2] == b"\xff\xd8"
