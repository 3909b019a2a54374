"""Rendering of build results for people: summary tables and a progress bar (Rich)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rich.console import Console

    from .build.manifest import Manifest
    from .build.pipeline import BuildResult, Progress


def console(stderr: bool = False) -> Console:
    from rich.console import Console

    return Console(stderr=stderr, highlight=False, soft_wrap=True)


@contextmanager
def progress_bar(enabled: bool) -> Iterator[Progress | None]:
    """A progress callback drawing a Rich bar on stderr, or None when off or not a terminal."""
    if not enabled or not sys.stderr.isatty():
        yield None
        return
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("clips"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console(stderr=True),
        transient=True,
    )
    tasks: dict[str, Any] = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = bar.add_task(stage, total=total or None)
        bar.update(tasks[stage], completed=done, total=total or None)

    with bar:
        yield update


def build_summary(result: BuildResult) -> list[str]:
    """The lines printed after a build: samples by task and split, frames, rejects, speed."""
    m = result.manifest
    ran = f"built {result.shards_run} shard task(s)" + (
        f", reused {result.shards_reused}" if result.shards_reused else ""
    )
    if m is None:
        shown = ", ".join(result.missing[:5]) + (" ..." if len(result.missing) > 5 else "")
        return [
            f"slice done: {ran}",
            f"  {len(result.missing)} shard task(s) of other slices unfinished ({shown}); the "
            "slice that completes the set, or `wisead-data finalize`, writes the manifest",
        ]
    c = m.counts
    lines = [f"{m.source}: {'up to date (nothing to do)' if result.up_to_date else ran}"]
    lines.append(
        f"  raw records {c.records:,}; candidates {c.input:,} = {c.samples_total:,} samples + "
        f"{c.rejects_total:,} rejects + {c.skipped_total:,} skipped"
    )
    if m.sample:
        ids, n = m.sample["ids"], m.sample["n"]
        lines.append(
            f"  sample: {len(ids):,} drawn (seed {m.sample['seed']}) of "
            f"{m.sample['candidates']:,} candidates, {c.samples_total:,} built"
            + (f"; fewer than the {n:,} asked" if c.samples_total < n else "")
        )
    for task, by_split in c.samples.items():
        for split, n in by_split.items():
            lines.append(f"  samples  {task:<12} {split:<6} {n:>9,}")
    lines.append(f"  samples  {'total':<12} {'':<6} {c.samples_total:>9,}")
    lines.append(f"  frames   {c.frames:>25,}  ({_mb(shard_bytes(m, 'frames'))})")
    for reason, n in c.rejects.items():
        lines.append(f"  rejected {reason:<19} {n:>9,}")
    for reason, n in c.skipped.items():
        lines.append(f"  skipped  {reason:<19} {n:>9,}")
    for note in m.notes:
        lines.append(f"  note: {note}")
    if not result.up_to_date:
        secs = max(result.seconds, 1e-9)
        lines.append(
            f"  time {result.seconds:.1f} s: {c.samples_total / secs:,.0f} samples/s, "
            f"{c.frames / secs:,.0f} frames/s, {_mb(shard_bytes(m) / secs)}/s"
        )
    return lines


def shard_bytes(m: Manifest, table: str | None = None) -> int:
    return sum(s["bytes"] for s in m.shards if table is None or s["table"] == table)


def _mb(n: float) -> str:
    return f"{n / 1e6:,.1f} MB"
