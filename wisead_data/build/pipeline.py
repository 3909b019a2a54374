"""`build`: scan -> plan -> execute -> finalize, resumable (DESIGN section 2)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import RawLayoutError, ResumeError, UsageError
from ..sources import get_source
from ..sources.base import ClipScan, Source, SourceOptions
from .execute import ExecContext, reject_rows
from .executors import EXECUTORS, scan_all
from .finalize import ScanSummary, finalize, missing_shards, plan_path, valid_marker
from .manifest import Manifest
from .plan import (
    DEFAULT_SHARD_SIZE,
    BuildConfig,
    ShardTask,
    cut_shards,
    draw_sample,
    limit_clips,
    plan_hash,
    select_splits,
    sort_clips,
)
from .shards import stale_temp_files, write_json_atomic, write_table

Progress = Callable[[str, int, int], None]  # (stage, done, total)


@dataclass
class BuildResult:
    manifest: Manifest | None  # None: a slice finished but other slices' shard tasks have not
    seconds: float
    shards_run: int
    shards_reused: int
    up_to_date: bool
    missing: list[str] = dataclasses.field(default_factory=list)  # unfinished shard tasks


def make_options(src: Source, options: dict[str, Any] | None) -> SourceOptions:
    """The source's options dataclass from a plain dict; unknown names are a usage error."""
    options = {k: v for k, v in (options or {}).items() if v is not None}
    fields = {f.name: f for f in dataclasses.fields(src.Options)}
    unknown = sorted(set(options) - set(fields))
    if unknown:
        flags = ", ".join("--" + k.replace("_", "-") for k in unknown)
        valid = ", ".join("--" + k.replace("_", "-") for k in fields) or "none"
        raise UsageError(f"{flags} does not apply to source {src.name!r} (its options: {valid})")
    for name, value in options.items():
        if isinstance(value, list):
            options[name] = tuple(value)
    return src.Options(**options)


def clean_source(out: Path, source: str) -> None:
    """Remove every output of `source` in the corpus, manifest first (the commit point)."""
    (out / "manifests" / f"{source}.json").unlink(missing_ok=True)
    for folder in (out / "samples" / source, out / "frames" / source, out / "_work" / source):
        shutil.rmtree(folder, ignore_errors=True)
    (out / "rejects" / f"{source}.parquet").unlink(missing_ok=True)


def _remove_temp_files(out: Path, source: str) -> None:
    """Temporary files of killed writers; never those of a slice still running."""
    folders = [out / t / source for t in ("samples", "frames", "_work")]
    for folder in [*folders, out / "rejects", out / "manifests"]:
        for tmp in stale_temp_files(folder):
            tmp.unlink(missing_ok=True)


def _has_output(out: Path, source: str) -> bool:
    return any(
        p.exists()
        for p in (
            out / "samples" / source,
            out / "frames" / source,
            out / "manifests" / f"{source}.json",
            out / "rejects" / f"{source}.parquet",
        )
    )


def _diff(saved: dict[str, Any], current: dict[str, Any], prefix: str = "") -> list[str]:
    out = []
    for key in sorted(set(saved) | set(current)):
        a, b = saved.get(key), current.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += _diff(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key} {json.dumps(a)} -> {json.dumps(b)}")
    return out


def _check_resume(work: Path, config: BuildConfig, phash: str, n_shards: int) -> bool:
    """True when a saved plan matches (resume); raise when it differs; False when none."""
    plan_file = work / "plan.json"
    if not plan_file.exists():
        return False
    saved = json.loads(plan_file.read_text())
    if saved.get("config_hash") != config.hash:
        changes = "; ".join(_diff(saved.get("config", {}), config.hashed())) or "unknown"
        raise ResumeError(
            f"the corpus already holds a {config.source} build with another config ({changes}); "
            "rerun with --overwrite to rebuild it, or repeat the earlier options to resume"
        )
    if saved.get("plan_hash") != phash:
        raise ResumeError(
            f"the raw {config.source} release differs from the one the saved plan was made from "
            f"({saved.get('shards')} shard tasks then, {n_shards} now, or changed annotations); "
            "rerun with --overwrite to rebuild from the current release"
        )
    return True


def scan_source(
    src: Source,
    raw: Path,
    options: SourceOptions,
    limit: int | None,
    splits: tuple[str, ...] | None,
    workers: int = 1,
) -> list[ClipScan]:
    if not raw.is_dir():
        what = "is a file, not a folder" if raw.exists() else "no such folder"
        raise RawLayoutError(
            f"{raw}: raw {src.name} release not found ({what}); point --raw at the "
            f"release root (`wisead-data sources` shows the layout {src.name} expects)"
        )
    scans = sort_clips(scan_all(src, raw, options, workers))
    select_splits(scans, splits)  # before the limit: --limit N counts clips of these splits
    return limit_clips(scans, limit)


def _save_plan(
    out: Path,
    config: BuildConfig,
    phash: str,
    shards: list[ShardTask],
    scans: list[ClipScan],
    summary: ScanSummary,
    *,
    write_plan: bool,
) -> dict[str, Any]:
    """The scan's rejects (rewritten every run: deterministic and cheap) and the plan: config,
    hashes, the shard cut and the scan summary, for people, resumes and `finalize`."""
    source = config.source
    work = out / "_work" / source
    work.mkdir(parents=True, exist_ok=True)
    scan_rejects = [r for s in scans for r in s.rejects]
    rel = f"_work/{source}/scan-rejects.parquet"
    write_table(out, rel, reject_rows(source, scan_rejects), "rejects")
    plan = {
        "source": source,
        "config": config.hashed(),
        "config_hash": config.hash,
        "plan_hash": phash,
        "shards": len(shards),
        "scan": summary.to_dict(),
        "shard_tasks": [
            {
                "name": s.name,
                "clips": len(s.clips),
                "est_bytes": s.est_bytes,
                "first_clip": s.clips[0].clip_id,
                "last_clip": s.clips[-1].clip_id,
            }
            for s in shards
        ],
    }
    if write_plan:  # identical content from every slice, written atomically
        write_json_atomic(plan_path(out, source), json.dumps(plan, indent=1))
    return plan


def build(
    source: str,
    raw: Path,
    out: Path,
    *,
    workers: int = 1,
    executor: str = "local",
    overwrite: bool = False,
    limit: int | None = None,
    splits: tuple[str, ...] | list[str] | None = None,
    sample: int | None = None,
    seed: int = 0,
    shard_size: int = DEFAULT_SHARD_SIZE,
    jpeg_quality: int = 95,
    max_side: int | None = None,
    options: dict[str, Any] | None = None,
    num_shards: int | None = None,
    shard_index: int | None = None,
    retry_rejects: bool = False,
    progress: Progress | None = None,
) -> BuildResult:
    """Build `source` from the raw release at `raw` into the corpus at `out`.

    Rerunning the same call resumes from the completion markers; `overwrite` starts clean.
    With `num_shards`/`shard_index` only the shard tasks i with i % num_shards == shard_index
    run (one slice of, say, a Slurm array); the slice that completes the set writes the
    manifest, or `wisead-data finalize` does. `retry_rejects` reruns the shard tasks whose
    execution rejected samples (a missing or corrupt file that has since been fixed).
    """
    started = time.monotonic()
    src = get_source(source)
    if workers < 1:
        raise UsageError(f"--workers {workers}: expected 1 or more")
    if executor not in EXECUTORS:
        raise UsageError(f"--executor {executor}: expected one of {', '.join(EXECUTORS)}")
    if not 1 <= jpeg_quality <= 100:
        raise UsageError(f"--jpeg-quality {jpeg_quality}: expected 1..100")
    if max_side is not None and max_side < 1:
        raise UsageError(f"--max-side {max_side}: expected a positive number of pixels")
    _check_slice(num_shards, shard_index, overwrite)
    if sample is not None and sample < 1:
        raise UsageError(f"--sample {sample}: expected a positive number of samples")
    if limit is not None and limit < 0:
        raise UsageError(f"--limit {limit}: expected 0 or more")
    unknown_splits = sorted(set(splits or ()) - set(src.splits))
    if unknown_splits:
        raise UsageError(
            f"--split {', '.join(unknown_splits)}: {source} has splits {', '.join(src.splits)}"
        )
    opts = make_options(src, options)
    config = BuildConfig(
        source=source,
        shard_size=shard_size,
        jpeg_quality=jpeg_quality,
        max_side=max_side,
        limit=limit,
        splits=tuple(sorted(splits)) if splits else None,
        sample=sample,
        seed=seed,
        options=opts.to_dict(),
    )
    raw, out = Path(raw).resolve(), Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {out}: is a file; expected a corpus folder (or a new path)")
    work = out / "_work" / source

    if progress:
        progress("scan", 0, 0)
    scans = scan_source(src, raw, opts, limit, config.splits, workers)
    draw = draw_sample(scans, sample, seed)
    if progress:
        progress("scan", len(scans), len(scans))
    clips = [s.task for s in scans if s.task is not None and s.task.samples]
    shards = cut_shards(clips, shard_size)
    summary = ScanSummary.of(src, scans, draw)
    phash = plan_hash(config.hash, shards, scans, summary.to_dict())
    if overwrite:  # only now: a failed scan (say, a mistyped --raw) leaves the old build intact
        clean_source(out, source)
    resuming = _check_resume(work, config, phash, len(shards))
    if not resuming and _has_output(out, source):
        # output but no plan: a foreign build, unless a concurrent slice saved the plan meanwhile
        resuming = _check_resume(work, config, phash, len(shards))
    if not resuming and _has_output(out, source):
        raise ResumeError(
            f"{out} already holds {source} output without a saved plan (an older or foreign "
            "build); rerun with --overwrite to replace it"
        )
    manifest_path = out / "manifests" / f"{source}.json"
    if resuming and manifest_path.exists() and not retry_rejects:
        manifest = Manifest.load(manifest_path)
        if manifest.plan_hash == phash:
            return BuildResult(manifest, time.monotonic() - started, 0, len(shards), True)

    plan = _save_plan(out, config, phash, shards, scans, summary, write_plan=not resuming)
    _remove_temp_files(out, source)

    ctx = ExecContext(source, raw, out, phash, jpeg_quality, max_side, config.hash)
    mine = [s for s in shards if num_shards is None or s.index % num_shards == shard_index]
    pending = [s for s in mine if _needs_run(out, source, s.name, phash, retry_rejects)]
    total_clips = sum(len(s.clips) for s in mine)
    done_clips = total_clips - sum(len(s.clips) for s in pending)
    if progress:
        progress("build", done_clips, total_clips)

    def on_done(shard: ShardTask, marker: dict[str, Any]) -> None:
        nonlocal done_clips
        done_clips += len(shard.clips)
        if progress:
            progress("build", done_clips, total_clips)

    EXECUTORS[executor](pending, ctx, workers, on_done)
    markers, missing = missing_shards(out, plan)
    seconds = time.monotonic() - started
    _remove_temp_files(out, source)  # again: workers of a killed run may have died since
    if missing:
        return BuildResult(None, seconds, len(pending), len(mine) - len(pending), False, missing)
    manifest = finalize(out, plan, markers)
    return BuildResult(manifest, seconds, len(pending), len(mine) - len(pending), False)


def _needs_run(out: Path, source: str, name: str, phash: str, retry_rejects: bool) -> bool:
    marker = valid_marker(out, source, name, phash)
    return marker is None or (retry_rejects and bool(marker["rejects"]))


def _check_slice(num_shards: int | None, shard_index: int | None, overwrite: bool) -> None:
    if num_shards is None and shard_index is None:
        return
    if num_shards is None or shard_index is None:
        raise UsageError(
            "--num-shards and --shard-index go together, e.g. --num-shards 8 --shard-index 0 .. 7"
        )
    if num_shards < 1:
        raise UsageError(f"--num-shards {num_shards}: expected 1 or more")
    if not 0 <= shard_index < num_shards:
        raise UsageError(
            f"--shard-index {shard_index}: expected 0 .. {num_shards - 1} "
            f"for --num-shards {num_shards}"
        )
    if overwrite:
        raise UsageError(
            "--overwrite cannot go with --shard-index (a slice would delete the other slices' "
            "output); remove the old build first (the source's samples/, frames/ and _work/ "
            "folders, manifests/ and rejects/ files), then start the slices"
        )


__all__ = ["BuildResult", "build"]
