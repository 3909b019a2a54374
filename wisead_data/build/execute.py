"""One shard task: read or decode its clips' frames once, write its Parquet parts, then its
completion marker (written last, in its own folder)."""

from __future__ import annotations

import hashlib
import json
from collections import Counter, defaultdict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa

from .. import frames as fr
from ..schemas import FRAMES, REJECTS, SAMPLES
from ..sources.base import ClipTask, Reject, SampleSpec
from .plan import ShardTask
from .shards import ParquetSink, ShardFile, marker_path, write_json_atomic, write_table


@dataclass(frozen=True)
class ExecContext:
    """What a shard task needs besides its clips; picklable for process and Ray workers."""

    source: str
    raw: Path
    out: Path
    plan_hash: str
    jpeg_quality: int = 95
    max_side: int | None = None
    config_hash: str = ""

    @property
    def work(self) -> Path:
        return self.out / "_work" / self.source

    def file_metadata(self, shard_name: str) -> dict[str, str]:
        """Key-value metadata of every part: which build and shard task wrote it."""
        meta = {
            "source": self.source,
            "shard": shard_name,
            "config_hash": self.config_hash,
            "plan_hash": self.plan_hash,
        }
        return {"wisead_data": json.dumps(meta, sort_keys=True)}


@dataclass
class ClipOutput:
    frames: list[dict[str, Any]]
    samples: list[dict[str, Any]]
    rejects: list[Reject]


def frame_id(source: str, clip_id: str, index: int) -> str:
    return f"{source}/{clip_id}/{index}"


def _frame_row(
    ctx: ExecContext, clip_id: str, index: int, time_s: float | None, enc: fr.EncodedFrame
) -> dict[str, Any]:
    return {
        "frame_id": frame_id(ctx.source, clip_id, index),
        "clip_id": clip_id,
        "index": index,
        "time_s": time_s,
        "width": enc.width,
        "height": enc.height,
        "image": {"bytes": enc.data, "path": f"{ctx.source}/{clip_id}/{index:06d}.jpg"},
        "sha256": hashlib.sha256(enc.data).hexdigest(),
    }


def _sample_row(
    ctx: ExecContext,
    clip_id: str,
    s: SampleSpec,
    indices: list[int],
    times: list[float | None],
    extra_meta: dict[str, Any] | None = None,
) -> dict[str, Any]:
    meta = dict(s.meta, **(extra_meta or {}))
    return {
        "id": s.id,
        "source": ctx.source,
        "task": s.task,
        "split": s.split,
        "clip_id": clip_id,
        "frame_ids": [frame_id(ctx.source, clip_id, i) for i in indices],
        "frame_times": None if all(t is None for t in times) else times,
        "question": s.question,
        "answer": s.answer,
        "references": s.references,
        "target_point": s.target_point,
        "waypoints": s.waypoints,
        "template": s.template,
        "meta": json.dumps(meta, sort_keys=True, ensure_ascii=False),
    }


def _reject(clip: ClipTask, s: SampleSpec, reason: str, detail: str) -> Reject:
    return Reject(reason, detail, s.record, s.task, s.split, clip.clip_id, s.id, s.input)


def _portable(message: object, raw: Path) -> str:
    """An error message with the local raw root taken out, so rows hold no local paths."""
    return str(message).replace(str(raw) + "/", "").replace(str(raw), ".")


def run_file_clip(clip: ClipTask, ctx: ExecContext) -> ClipOutput:
    """A clip of image files: each file read once; samples using an unreadable one rejected."""
    encoded: dict[int, fr.EncodedFrame] = {}
    failed: dict[int, str] = {}
    times = {f.index: f.time_s for f in clip.files}
    for f in clip.files:
        try:
            data = (ctx.raw / f.path).read_bytes()
            encoded[f.index] = fr.image_file_frame(
                data, crop=f.crop, max_side=ctx.max_side, quality=ctx.jpeg_quality
            )
        except FileNotFoundError:
            failed[f.index] = f"{f.path}: file missing"
        except (OSError, fr.FrameError) as exc:
            failed[f.index] = f"{f.path}: {_portable(exc, ctx.raw)}"
    out = ClipOutput([], [], [])
    used: set[int] = set()
    for s in clip.samples:
        indices = list(s.frames or ())
        bad = [i for i in indices if i in failed or i not in encoded]
        if bad:
            detail = failed.get(bad[0], f"frame {bad[0]} is not among the clip's files")
            out.rejects.append(_reject(clip, s, "missing_frame", detail))
            continue
        used.update(indices)
        out.samples.append(_sample_row(ctx, clip.clip_id, s, indices, [times[i] for i in indices]))
    for i in sorted(used):
        out.frames.append(_frame_row(ctx, clip.clip_id, i, times[i], encoded[i]))
    return out


def _sample_indices(s: SampleSpec, n: int, fps: float | None) -> list[int] | None:
    """The 5 frame indices of a video sample in a clip of n decoded frames (None: bad window)."""
    if s.window is None:
        return fr.uniform_indices(0, n - 1)
    rng = fr.window_range(s.window[0], s.window[1], fps or 0.0, n) if fps else None
    return fr.uniform_indices(*rng) if rng else None


def run_video_clip(clip: ClipTask, ctx: ExecContext) -> ClipOutput:
    """A GIF or video clip: decoded once for all its samples, only their frames kept."""
    assert clip.video is not None
    out = ClipOutput([], [], [])

    def select(n: int, fps: float | None) -> set[int]:
        return {i for s in clip.samples for i in (_sample_indices(s, n, fps) or ())}

    try:
        decoded = fr.decode_clip(ctx.raw / clip.video.path, clip.video.kind, select)
    except FileNotFoundError:
        for s in clip.samples:
            out.rejects.append(_reject(clip, s, "missing_video", f"{clip.video.path}: not found"))
        return out
    except (OSError, fr.FrameError) as exc:
        for s in clip.samples:
            detail = f"{clip.video.path}: {_portable(exc, ctx.raw)}"
            out.rejects.append(_reject(clip, s, "corrupt_video", detail))
        return out
    picks: list[tuple[SampleSpec, list[int]]] = []
    for s in clip.samples:
        indices = _sample_indices(s, decoded.n, decoded.fps)
        if indices is None:
            detail = (
                f"window {list(s.window or ())} s selects no frame of the {decoded.n} decoded "
                f"at {decoded.fps} fps"
            )
            out.rejects.append(_reject(clip, s, "bad_time_range", detail))
            continue
        picks.append((s, indices))
    needed = sorted({i for _, idx in picks for i in idx})
    for i in needed:
        rgb = fr.fit_max_side(decoded.frames[i], ctx.max_side)
        enc = fr.encode_jpeg(rgb, ctx.jpeg_quality)
        out.frames.append(_frame_row(ctx, clip.clip_id, i, decoded.times[i], enc))
    for s, indices in picks:
        times = [decoded.times[i] for i in indices]
        extra = {"decoded_frames": decoded.n}
        out.samples.append(_sample_row(ctx, clip.clip_id, s, indices, times, extra))
    return out


def run_clip(clip: ClipTask, ctx: ExecContext) -> ClipOutput:
    return run_video_clip(clip, ctx) if clip.video is not None else run_file_clip(clip, ctx)


def reject_rows(source: str, rejects: list[Reject]) -> pa.Table:
    rows = [
        {
            "source": source,
            "task": r.task,
            "split": r.split,
            "clip_id": r.clip_id,
            "record": r.record,
            "input": r.input,
            "sample_id": r.sample_id,
            "reason": r.reason,
            "detail": r.detail,
        }
        for r in rejects
    ]
    return pa.Table.from_pylist(rows, schema=REJECTS)


def run_shard(shard: ShardTask, ctx: ExecContext) -> dict[str, Any]:
    """Execute one shard task and return its completion marker (also written to disk last)."""
    import cv2

    cv2.setNumThreads(1)
    frames_rel = f"frames/{ctx.source}/{shard.name}.parquet"
    file_meta = ctx.file_metadata(shard.name)
    frames_sink = ParquetSink(ctx.out, frames_rel, FRAMES.with_metadata(file_meta), "frames", None)
    samples: dict[str, list[dict[str, Any]]] = defaultdict(list)
    rejects: list[Reject] = []
    try:
        for clip in shard.clips:
            result = run_clip(clip, ctx)
            for row in result.frames:
                frames_sink.add(row, len(row["image"]["bytes"]))
            for row in result.samples:
                samples[row["split"]].append(row)
            rejects.extend(result.rejects)
        files: list[ShardFile] = []
        if frames_sink.total_rows:
            files.append(frames_sink.commit())
        else:
            frames_sink.abort()
    except BaseException:
        frames_sink.abort()
        raise
    counts: Counter[tuple[str, str]] = Counter()
    for split in sorted(samples):
        rows = samples[split]
        counts.update((r["task"], split) for r in rows)
        rel = f"samples/{ctx.source}/{split}/{shard.name}.parquet"
        files.append(
            write_table(
                ctx.out,
                rel,
                pa.Table.from_pylist(rows, schema=SAMPLES.with_metadata(file_meta)),
                "samples",
                split,
            )
        )
    reject_file = None
    if rejects:
        rel = f"_work/{ctx.source}/rejects/{shard.name}.parquet"
        reject_file = write_table(ctx.out, rel, reject_rows(ctx.source, rejects), "rejects")
    by_task: dict[str, dict[str, int]] = defaultdict(dict)
    for (task, split), n in sorted(counts.items()):
        by_task[task][split] = n
    marker = {
        "shard": shard.name,
        "plan_hash": ctx.plan_hash,
        "clips": len(shard.clips),
        "files": [f.to_dict() for f in files],
        "samples": dict(by_task),
        "frames": sum(f.rows for f in files if f.table == "frames"),
        "rejects": dict(sorted(Counter(r.reason for r in rejects).items())),
        "reject_file": reject_file.to_dict() if reject_file else None,
    }
    write_json_atomic(marker_path(ctx.out, ctx.source, shard.name), json.dumps(marker, indent=1))
    return marker
