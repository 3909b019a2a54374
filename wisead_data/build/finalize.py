"""Finalize: merge the shard tasks' completion markers into the build manifest, written last
and atomically. Works from what a build saved (`_work/<source>/plan.json` and the markers), so
the slices of a sliced build (`--num-shards N --shard-index I`) need no rescan to finish."""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from ..errors import CorpusError
from ..sources.base import ClipScan, Source
from ..templates import load_templates
from .manifest import Manifest, build_counts, merge_rejects, now_utc
from .shards import marker_path


@dataclass
class ScanSummary:
    """What finalize needs from the scan, saved in plan.json."""

    records: int
    candidates: int
    skipped: dict[str, int]
    scan_rejects: dict[str, int]
    templates: list[dict[str, Any]]
    notes: list[str] = field(default_factory=list)
    drawn: list[str] | None = None  # ids of a seeded --sample draw
    drawn_from: int | None = None  # the candidates it drew from

    @classmethod
    def of(
        cls, src: Source, scans: list[ClipScan], draw: tuple[list[str], int] | None
    ) -> ScanSummary:
        skipped: Counter[str] = Counter()
        for s in scans:
            skipped.update(s.skipped)
        used = {sp.template for s in scans if s.task for sp in s.task.samples}
        templates = load_templates(src.name).values()
        return cls(
            records=sum(s.records for s in scans),
            candidates=sum(s.candidates for s in scans),
            skipped=dict(sorted((k, v) for k, v in skipped.items() if v)),
            scan_rejects=dict(sorted(Counter(r.reason for s in scans for r in s.rejects).items())),
            templates=[t.manifest_entry() for t in templates if t.ref in used],
            notes=src.notes() + _clip_notes(scans),
            drawn=draw[0] if draw else None,
            drawn_from=draw[1] if draw else None,
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _clip_notes(scans: list[ClipScan], shown: int = 5) -> list[str]:
    """The clips' own notes: the first few verbatim, then how many more."""
    notes = [n for s in scans for n in s.notes]
    more = [f"... and {len(notes) - shown} more clip notes"] if len(notes) > shown else []
    return notes[:shown] + more


def plan_path(out: Path, source: str) -> Path:
    return out / "_work" / source / "plan.json"


def valid_marker(out: Path, source: str, shard_name: str, phash: str) -> dict[str, Any] | None:
    """The shard task's marker when it belongs to this plan and its files are all in place."""
    try:
        marker: dict[str, Any] = json.loads(marker_path(out, source, shard_name).read_text())
    except (OSError, ValueError):
        return None
    if marker.get("plan_hash") != phash:
        return None
    files = list(marker["files"]) + ([marker["reject_file"]] if marker["reject_file"] else [])
    for f in files:
        p = out / f["path"]
        if not p.is_file() or p.stat().st_size != f["bytes"]:
            return None
    return marker


def finalize(out: Path, plan: dict[str, Any], markers: list[dict[str, Any]]) -> Manifest:
    """Write `manifests/<source>.json` from the saved plan and every shard task's marker."""
    source = plan["source"]
    summary = ScanSummary(**plan["scan"])
    reject_parts = [out / "_work" / source / "scan-rejects.parquet"] + [
        out / m["reject_file"]["path"] for m in markers if m["reject_file"]
    ]
    counts = build_counts(
        records=summary.records,
        candidates=summary.candidates,
        markers=markers,
        scan_rejects=Counter(summary.scan_rejects),
        skipped=Counter(summary.skipped),
    )
    rows = sum(pq.read_metadata(p).num_rows for p in reject_parts if p.exists())
    if rows != counts.rejects_total:  # checked before anything is written
        raise CorpusError(
            f"{source}: the saved reject rows ({rows}) and the plan's counts "
            f"({counts.rejects_total}) differ: the work folder mixes two builds; rebuild with "
            "--overwrite"
        )
    rejects_file = merge_rejects(out, source, reject_parts)
    shard_files = sorted(
        (f for m in markers for f in m["files"]), key=lambda f: (f["table"], f["path"])
    )
    shard_files.append(rejects_file.to_dict())
    manifest = Manifest(
        source=source,
        created_at=now_utc(),
        config=plan["config"],
        config_hash=plan["config_hash"],
        plan_hash=plan["plan_hash"],
        templates=summary.templates,
        counts=counts,
        shards=shard_files,
        notes=summary.notes,
        sample=None
        if summary.drawn is None
        else {
            "n": plan["config"]["sample"],
            "seed": plan["config"]["seed"],
            "candidates": summary.drawn_from,
            "ids": summary.drawn,
        },
    )
    manifest.write(out / "manifests" / f"{source}.json")
    return manifest


def missing_shards(out: Path, plan: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """(markers of finished shard tasks, names of the unfinished ones), in plan order."""
    markers, missing = [], []
    for task in plan["shard_tasks"]:
        marker = valid_marker(out, plan["source"], task["name"], plan["plan_hash"])
        if marker is None:
            missing.append(task["name"])
        else:
            markers.append(marker)
    return markers, missing


def finalize_saved(out: Path, source: str) -> Manifest:
    """`wisead-data finalize`: the manifest of a (sliced) build whose shard tasks all finished;
    otherwise a CorpusError naming the unfinished ones."""
    path = plan_path(Path(out), source)
    try:
        plan = json.loads(path.read_text())
    except (OSError, ValueError):
        raise CorpusError(
            f"{path}: no saved {source} plan; run `wisead-data build {source} --raw DIR --out "
            f"{out}` (or its slices with --num-shards N --shard-index I) first"
        ) from None
    markers, missing = missing_shards(Path(out), plan)
    if missing:
        shown = ", ".join(missing[:10]) + (
            f" and {len(missing) - 10} more" if len(missing) > 10 else ""
        )
        raise CorpusError(
            f"{source}: {len(missing)} of {len(plan['shard_tasks'])} shard tasks have no "
            f"completion marker ({shown}); run the slices that hold them (same command, "
            "same --num-shards) and finalize again"
        )
    return finalize(Path(out), plan, markers)
