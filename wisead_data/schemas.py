"""Arrow schemas of the corpus tables (DESIGN section 3), mirrored in `schemas/*.json`."""

from __future__ import annotations

import json
from functools import cache
from typing import Any

import pyarrow as pa

IMAGE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])

SAMPLES = pa.schema(
    [
        ("id", pa.string()),
        ("source", pa.string()),
        ("task", pa.string()),
        ("split", pa.string()),
        ("clip_id", pa.string()),
        ("frame_ids", pa.list_(pa.string())),
        ("frame_times", pa.list_(pa.float64())),
        ("question", pa.string()),
        ("answer", pa.string()),
        ("references", pa.list_(pa.string())),
        ("target_point", pa.list_(pa.float64())),
        ("waypoints", pa.list_(pa.list_(pa.float64()))),
        ("template", pa.string()),
        ("meta", pa.string()),
    ]
)

FRAMES = pa.schema(
    [
        ("frame_id", pa.string()),
        ("clip_id", pa.string()),
        ("index", pa.int64()),
        ("time_s", pa.float64()),
        ("width", pa.int32()),
        ("height", pa.int32()),
        ("image", IMAGE),
        ("sha256", pa.string()),
    ]
)

REJECTS = pa.schema(
    [
        ("source", pa.string()),
        ("task", pa.string()),
        ("split", pa.string()),
        ("clip_id", pa.string()),
        ("record", pa.int64()),
        ("input", pa.string()),
        ("sample_id", pa.string()),
        ("reason", pa.string()),
        ("detail", pa.string()),
    ]
)

TABLES = {"samples": SAMPLES, "frames": FRAMES, "rejects": REJECTS}

# `wisead-data query` views built from the manifests (not files): one row per listed file ...
SHARDS_VIEW = pa.schema(
    [
        ("source", pa.string()),
        ("path", pa.string()),
        ("table", pa.string()),
        ("split", pa.string()),
        ("rows", pa.int64()),
        ("bytes", pa.int64()),
        ("sha256", pa.string()),
    ]
)
# ... and one row per finished build.
MANIFESTS_VIEW = pa.schema(
    [
        ("source", pa.string()),
        ("created_at", pa.string()),
        ("config_hash", pa.string()),
        ("wisead_data_version", pa.string()),
        ("records", pa.int64()),
        ("input", pa.int64()),
        ("samples", pa.int64()),
        ("frames", pa.int64()),
        ("rejects", pa.int64()),
        ("skipped", pa.int64()),
        ("config", pa.string()),
    ]
)


def schema_to_json(schema: pa.Schema) -> list[dict[str, Any]]:
    """A plain description of an Arrow schema: [{name, type, nullable}], as in schemas/*.json."""
    return [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in schema]


@cache
def manifest_json_schema() -> dict[str, Any]:
    from .resources import resource_dir

    return json.loads((resource_dir("schemas") / "manifest.schema.json").read_text())
