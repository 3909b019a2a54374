"""`verify`: is a corpus what its manifests say? Checksums, row counts, schemas, counts, and
every sample's frame ids resolving to a stored frame. Reports every problem, not the first."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..build.shards import file_sha256
from ..schemas import TABLES, manifest_json_schema
from .layout import Corpus, sql_list


@dataclass
class SourceReport:
    source: str
    files: int = 0
    bytes: int = 0
    samples: int = 0
    frames: int = 0
    problems: list[str] = field(default_factory=list)


def _check_manifest_schema(path: Path, report: SourceReport) -> None:
    """JSON Schema validation when `jsonschema` is installed (the `dev` extra); the manifest
    dataclass checks the structure and the counts either way."""
    try:
        import jsonschema
    except ImportError:
        return
    try:
        jsonschema.validate(json.loads(path.read_text()), manifest_json_schema())
    except jsonschema.ValidationError as exc:
        report.problems.append(f"{path.name}: does not follow manifest.schema.json: {exc.message}")


_SHARD_KEYS = ("path", "table", "rows", "bytes", "sha256")


def _check_files(corpus: Corpus, shards: list[dict[str, Any]], report: SourceReport) -> None:
    import pyarrow.parquet as pq

    for k, shard in enumerate(shards):
        missing = [key for key in _SHARD_KEYS if key not in shard]
        if missing or shard["table"] not in TABLES:
            what = f"lacks {', '.join(missing)}" if missing else f"has table {shard['table']!r}"
            report.problems.append(f"manifest shards[{k}] {what}; rebuild the source")
            continue
        path = corpus.root / shard["path"]
        if not path.is_file():
            report.problems.append(f"{shard['path']}: listed in the manifest but missing")
            continue
        size = path.stat().st_size
        report.files += 1
        report.bytes += size
        if size != shard["bytes"]:
            report.problems.append(f"{shard['path']}: {size} bytes, manifest says {shard['bytes']}")
            continue
        if file_sha256(path) != shard["sha256"]:
            report.problems.append(f"{shard['path']}: sha256 differs from the manifest")
            continue
        meta = pq.read_metadata(path)
        if meta.num_rows != shard["rows"]:
            report.problems.append(
                f"{shard['path']}: {meta.num_rows} rows, manifest says {shard['rows']}"
            )
        if not meta.schema.to_arrow_schema().equals(TABLES[shard["table"]]):
            report.problems.append(f"{shard['path']}: schema differs from schemas/{shard['table']}")


def _check_strays(corpus: Corpus, source: str, listed: set[str], report: SourceReport) -> None:
    found = [
        p
        for table in ("samples", "frames")
        for p in sorted((corpus.root / table / source).rglob("*.parquet"))
    ] + sorted((corpus.root / "rejects").glob(f"{source}*.parquet"))
    for path in found:
        rel = path.relative_to(corpus.root).as_posix()
        if rel not in listed:
            report.problems.append(f"{rel}: not listed in the manifest (a stray file)")
    if f"rejects/{source}.parquet" not in listed:
        report.problems.append(f"manifest lists no rejects/{source}.parquet")


def _check_config(manifest: Any, report: SourceReport) -> None:
    from ..build.plan import sha256_json

    if sha256_json(manifest.config) != manifest.config_hash:
        report.problems.append("config does not match config_hash (the manifest was edited)")


def _check_rejects(corpus: Corpus, source: str, counts: Any, report: SourceReport) -> None:
    import pyarrow.parquet as pq

    path = corpus.root / "rejects" / f"{source}.parquet"
    if not path.is_file():
        return  # reported by the file checks
    reasons = pq.read_table(path, columns=["reason"]).column("reason").to_pylist()
    found = {r: reasons.count(r) for r in sorted(set(reasons))}
    if found != counts.rejects:
        report.problems.append(
            f"rejects by reason {found} differ from the manifest {counts.rejects}"
        )


def _check_rows(corpus: Corpus, source: str, counts: Any, report: SourceReport) -> None:
    """Counts by task/split and frames against the manifest; every frame id resolves."""
    import duckdb

    samples = corpus.files("samples", source)
    frames = corpus.files("frames", source)
    con = duckdb.connect()
    try:
        s_src = f"read_parquet({sql_list(samples)}, hive_partitioning = false)" if samples else None
        f_src = f"read_parquet({sql_list(frames)}, hive_partitioning = false)" if frames else None
        by_task: dict[str, dict[str, int]] = {}
        if s_src:
            rows = con.sql(f"SELECT task, split, count(*) FROM {s_src} GROUP BY ALL").fetchall()
            for task, split, n in rows:
                by_task.setdefault(task, {})[split] = n
        report.samples = sum(n for d in by_task.values() for n in d.values())
        if {t: dict(sorted(d.items())) for t, d in sorted(by_task.items())} != counts.samples:
            report.problems.append(
                f"samples by task and split {by_task} differ from the manifest {counts.samples}"
            )
        n_frames = con.sql(f"SELECT count(*) FROM {f_src}").fetchall()[0][0] if f_src else 0
        report.frames = n_frames
        if n_frames != counts.frames:
            report.problems.append(f"{n_frames} frames, manifest says {counts.frames}")
        if s_src:
            bad_len = con.sql(f"SELECT count(*) FROM {s_src} WHERE len(frame_ids) <> 5")
            if (n := bad_len.fetchall()[0][0]) > 0:
                report.problems.append(f"{n} samples do not have exactly 5 frame ids")
            frame_ids = f"(SELECT frame_id FROM {f_src})" if f_src else "(SELECT NULL AS frame_id)"
            missing = con.sql(
                f"SELECT f, count(*) OVER () FROM (SELECT DISTINCT unnest(frame_ids) AS f FROM "
                f"{s_src}) s ANTI JOIN {frame_ids} fr ON s.f = fr.frame_id ORDER BY f LIMIT 3"
            ).fetchall()
            if missing:
                examples = ", ".join(m[0] for m in missing)
                report.problems.append(
                    f"{missing[0][1]} frame ids of samples resolve to no frame (e.g. {examples})"
                )
            dup = con.sql(f"SELECT count(*) - count(DISTINCT id) FROM {s_src}").fetchall()[0][0]
            if dup:
                report.problems.append(f"{dup} duplicate sample ids")
    finally:
        con.close()


def verify_source(corpus: Corpus, source: str) -> SourceReport:
    from ..errors import CorpusError

    report = SourceReport(source)
    try:
        manifest = corpus.manifest(source)
    except CorpusError as exc:
        report.problems.append(str(exc))
        return report
    _check_manifest_schema(corpus.manifest_path(source), report)
    _check_config(manifest, report)
    _check_files(corpus, manifest.shards, report)
    _check_strays(corpus, source, {str(s.get("path")) for s in manifest.shards}, report)
    if not report.problems:  # row checks read the files: only once they are intact
        _check_rows(corpus, source, manifest.counts, report)
        _check_rejects(corpus, source, manifest.counts, report)
    return report


def verify(corpus: Corpus) -> list[SourceReport]:
    return [verify_source(corpus, source) for source in corpus.sources()]
