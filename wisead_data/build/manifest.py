"""The build manifest (`manifests/<source>.json`): a versioned dataclass, written last and
atomically by `finalize`, the commit point of a build."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from .. import __version__
from ..errors import CorpusError
from ..schemas import REJECTS
from .shards import ShardFile, write_json_atomic, write_table

FORMAT_VERSION = 1


@dataclass
class Counts:
    records: int
    input: int
    samples: dict[str, dict[str, int]]
    samples_total: int
    frames: int
    rejects: dict[str, int]
    rejects_total: int
    skipped: dict[str, int]
    skipped_total: int


@dataclass
class Manifest:
    source: str
    created_at: str
    config: dict[str, Any]
    config_hash: str
    plan_hash: str
    templates: list[dict[str, Any]]
    counts: Counts
    shards: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)
    sample: dict[str, Any] | None = None  # a seeded draw: {n, seed, ids}
    wisead_data_version: str = __version__
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        if self.format_version != FORMAT_VERSION:
            raise CorpusError(
                f"manifest of {self.source!r} has format_version {self.format_version}; this "
                f"wisead-data reads version {FORMAT_VERSION}: rebuild it with --overwrite or "
                f"use the wisead-data that wrote it ({self.wisead_data_version})"
            )
        c = self.counts
        if c.input != c.samples_total + c.rejects_total + c.skipped_total:
            raise CorpusError(
                f"manifest of {self.source!r} does not add up: input {c.input} != samples "
                f"{c.samples_total} + rejects {c.rejects_total} + skipped {c.skipped_total}"
            )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Manifest:
        data = dict(data)
        data["counts"] = Counts(**data["counts"])
        return cls(**data)

    @classmethod
    def load(cls, path: Path) -> Manifest:
        try:
            return cls.from_dict(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, ValueError, TypeError, KeyError) as exc:
            raise CorpusError(
                f"{path}: unreadable build manifest ({exc}); rebuild the source with --overwrite"
            ) from None

    def write(self, path: Path) -> None:
        write_json_atomic(path, json.dumps(self.to_dict(), indent=2, ensure_ascii=False) + "\n")


def merge_rejects(out: Path, source: str, parts: list[Path]) -> ShardFile:
    """All reject rows of a build (scan + shard tasks) in one file, in a stable order."""
    tables = [pq.read_table(p, schema=REJECTS) for p in parts if p.exists()]
    table = pa.concat_tables(tables) if tables else REJECTS.empty_table()
    table = table.sort_by(
        [
            ("input", "ascending"),
            ("record", "ascending"),
            ("task", "ascending"),
            ("sample_id", "ascending"),
            ("reason", "ascending"),
        ]
    )
    return write_table(out, f"rejects/{source}.parquet", table, "rejects")


def now_utc() -> str:
    return datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")


def build_counts(
    records: int,
    candidates: int,
    markers: list[dict[str, Any]],
    scan_rejects: Counter[str],
    skipped: Counter[str],
) -> Counts:
    samples: dict[str, dict[str, int]] = {}
    rejects: Counter[str] = Counter(scan_rejects)
    frames = 0
    for m in markers:
        for task, by_split in m["samples"].items():
            for split, n in by_split.items():
                samples.setdefault(task, {}).setdefault(split, 0)
                samples[task][split] += n
        rejects.update(m["rejects"])
        frames += m["frames"]
    samples = {t: dict(sorted(s.items())) for t, s in sorted(samples.items())}
    return Counts(
        records=records,
        input=candidates,
        samples=samples,
        samples_total=sum(n for s in samples.values() for n in s.values()),
        frames=frames,
        rejects=dict(sorted((k, v) for k, v in rejects.items() if v)),
        rejects_total=sum(rejects.values()),
        skipped=dict(sorted((k, v) for k, v in skipped.items() if v)),
        skipped_total=sum(skipped.values()),
    )
