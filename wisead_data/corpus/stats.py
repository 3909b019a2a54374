"""`stats`: what a corpus holds, from its manifests (no data file is read)."""

from __future__ import annotations

from .layout import Corpus


def stats_lines(corpus: Corpus) -> list[str]:
    lines = [f"{'source':<9} {'task':<12} {'split':<6} {'samples':>9}"]
    totals = {"samples": 0, "frames": 0, "bytes": 0}
    manifests = corpus.manifests()
    for source, m in manifests.items():
        for task, by_split in m.counts.samples.items():
            for split, n in by_split.items():
                lines.append(f"{source:<9} {task:<12} {split:<6} {n:>9,}")
        totals["samples"] += m.counts.samples_total
    lines.append("")
    lines.append(f"{'source':<9} {'frames':>9} {'MB':>10} {'rejects':>8} {'skipped':>8}  built")
    for source, m in manifests.items():
        size = sum(s["bytes"] for s in m.shards)
        totals["frames"] += m.counts.frames
        totals["bytes"] += size
        lines.append(
            f"{source:<9} {m.counts.frames:>9,} {size / 1e6:>10,.1f} {m.counts.rejects_total:>8,} "
            f"{m.counts.skipped_total:>8,}  {m.created_at}"
        )
    for source, m in manifests.items():
        for reason, n in m.counts.rejects.items():
            lines.append(f"  {source} rejected {reason}: {n:,}")
        for reason, n in m.counts.skipped.items():
            lines.append(f"  {source} skipped {reason}: {n:,}")
    lines.append(
        f"total: {totals['samples']:,} samples, {totals['frames']:,} frames, "
        f"{totals['bytes'] / 1e6:,.1f} MB in {len(manifests)} source(s)"
    )
    for source in corpus.unfinished():
        lines.append(f"unfinished: {source} (no manifest: rerun its build to resume)")
    return lines
