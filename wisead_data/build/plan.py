"""Build config and plan: sorted clips cut into shard tasks by estimated output bytes.

The plan never depends on the worker count or the executor, so neither does the output. Its
hash (over the config hash and every shard's clip ids) is saved; a resume whose plan differs
is refused.
"""

from __future__ import annotations

import hashlib
import json
import random
import re
from dataclasses import dataclass, field
from typing import Any

from ..errors import UsageError
from ..sources.base import ClipScan, ClipTask, Reject

DEFAULT_SHARD_SIZE = 256 * 1024**2
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([KMGT]?)(I?B)?\s*$", re.IGNORECASE)


def parse_size(text: str | int) -> int:
    """Bytes in a size such as `256MB`, `1.5G`, `64KiB` or `1000000` (units of 1024)."""
    if isinstance(text, int):
        return text
    m = _SIZE.match(text)
    if not m:
        raise UsageError(
            f"--shard-size {text!r} is not a size; expected e.g. 256MB, 1GB or 500000000"
        )
    value = float(m.group(1)) * 1024 ** "_KMGT".index((m.group(2) or "_").upper())
    if value < 1:
        raise UsageError(f"--shard-size {text!r} must be at least 1 byte")
    return int(value)


@dataclass(frozen=True)
class BuildConfig:
    """What decides a build's output. `hashed()` is what a resume must match."""

    source: str
    shard_size: int = DEFAULT_SHARD_SIZE
    jpeg_quality: int = 95
    max_side: int | None = None
    limit: int | None = None
    splits: tuple[str, ...] | None = None
    sample: int | None = None  # a seeded subset of this many samples (e.g. a 500-sample eval set)
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)

    def hashed(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "shard_size": self.shard_size,
            "jpeg_quality": self.jpeg_quality,
            "max_side": self.max_side,
            "limit": self.limit,
            "splits": list(self.splits) if self.splits else None,
            "sample": self.sample,
            "seed": self.seed if self.sample is not None else None,  # only a draw uses it
            "options": self.options,
        }

    @property
    def hash(self) -> str:
        return sha256_json(self.hashed())


def sha256_json(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass
class ShardTask:
    """A fixed slice of the sorted clips; executed as a pure function of (slice, config)."""

    index: int
    clips: list[ClipTask]

    @property
    def est_bytes(self) -> int:
        return sum(c.est_bytes for c in self.clips)

    @property
    def name(self) -> str:
        return f"part-{self.index:05d}"


def cut_shards(clips: list[ClipTask], shard_size: int) -> list[ShardTask]:
    """Consecutive clips (already sorted) grouped until a shard reaches `shard_size` bytes."""
    shards: list[ShardTask] = []
    current: list[ClipTask] = []
    size = 0
    for clip in clips:
        current.append(clip)
        size += clip.est_bytes
        if size >= shard_size:
            shards.append(ShardTask(len(shards), current))
            current, size = [], 0
    if current:
        shards.append(ShardTask(len(shards), current))
    return shards


def sort_clips(scans: list[ClipScan]) -> list[ClipScan]:
    scans.sort(key=lambda s: s.clip_id)
    for prev, nxt in zip(scans, scans[1:], strict=False):
        if prev.clip_id == nxt.clip_id:
            raise RuntimeError(f"source yielded clip {prev.clip_id!r} twice (a scanner bug)")
    return scans


def limit_clips(scans: list[ClipScan], limit: int | None) -> list[ClipScan]:
    """The first `limit` clips (sorted) that still hold a sample or reject after the split
    selection; clips before the cut whose candidates were all skipped stay, as skips."""
    if limit is None:
        return scans
    kept: list[ClipScan] = []
    n = 0
    for scan in scans:
        if (scan.task is not None and scan.task.samples) or scan.rejects:
            if n == limit:
                break
            n += 1
        kept.append(scan)
    return kept


def plan_hash(
    config_hash: str, shards: list[ShardTask], scans: list[ClipScan], summary: dict[str, Any]
) -> str:
    """Hash of the config, the shard cut, every clip's content (frames, samples, rejects,
    skips) and the scan summary: any change of the raw release's annotations changes it."""
    h = hashlib.sha256(config_hash.encode())
    for shard in shards:
        h.update(f"|{shard.name}:{len(shard.clips)}".encode())
    for scan in scans:
        h.update(repr(scan).encode())
    h.update(sha256_json(summary).encode())
    return h.hexdigest()


def select_splits(scans: list[ClipScan], splits: tuple[str, ...] | None) -> None:
    """Samples and rejects of unselected splits become skipped (`split_not_selected`)."""
    if not splits:
        return
    for scan in scans:
        if scan.task is not None:
            keep = [s for s in scan.task.samples if s.split in splits]
            scan.skipped["split_not_selected"] += len(scan.task.samples) - len(keep)
            scan.task.samples = keep
        kept: list[Reject] = [r for r in scan.rejects if r.split is None or r.split in splits]
        scan.skipped["split_not_selected"] += len(scan.rejects) - len(kept)
        scan.rejects = kept


def draw_sample(scans: list[ClipScan], n: int | None, seed: int) -> tuple[list[str], int] | None:
    """Keep a seeded draw of `n` of the scanned samples (the rest: skipped `not_sampled`) and
    return (the drawn ids, sorted; the number of candidates drawn from); None without a draw.
    Scan rejects stay rejects.

    The draw depends only on the sorted candidate ids and the seed: not on file order, worker
    count or executor. Samples that execution later rejects (say, a corrupt video) stay drawn
    and show up as rejects, so a draw of 500 can build fewer; the manifest says which.
    """
    if n is None:
        return None
    ids = sorted(s.id for scan in scans if scan.task for s in scan.task.samples)
    chosen = set(random.Random(seed).sample(ids, min(n, len(ids))))
    for scan in scans:
        if scan.task is not None:
            keep = [s for s in scan.task.samples if s.id in chosen]
            scan.skipped["not_sampled"] += len(scan.task.samples) - len(keep)
            scan.task.samples = keep
    return sorted(chosen), len(ids)
