"""`wisead-data demo`: every source with a synthetic generator, generated and built."""

from __future__ import annotations

import shutil
import time
from pathlib import Path

from ..build.pipeline import Progress, build
from ..errors import UsageError
from . import generator, generator_names


def run_demo(out: Path, *, workers: int = 1, progress: Progress | None = None) -> list[str]:
    """Generate each raw release under `out/_raw/<source>`, build it into `out`, and return
    the summary lines (one row per source)."""
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not (out / "_raw").is_dir():
        raise UsageError(
            f"--out {out}: holds files and is not a demo corpus (no _raw/ folder); the demo "
            "rebuilds every source there from synthetic data: choose a new folder"
        )
    lines = [
        f"{'source':<9} {'samples':>8} {'frames':>7} {'rejects':>8} {'skipped':>8} {'seconds':>8}"
    ]
    started = time.monotonic()
    for source in generator_names():
        raw = out / "_raw" / source
        shutil.rmtree(raw, ignore_errors=True)
        generator(source)(raw, seed=0)
        result = build(source, raw, out, workers=workers, overwrite=True, progress=progress)
        assert result.manifest is not None  # an unsliced build always finalizes
        c = result.manifest.counts
        lines.append(
            f"{source:<9} {c.samples_total:>8} {c.frames:>7} {c.rejects_total:>8} "
            f"{c.skipped_total:>8} {result.seconds:>8.1f}"
        )
    lines.append(f"corpus at {out} ({time.monotonic() - started:.1f} s); next:")
    lines.append(f"  wisead-data verify {out}")
    lines.append(
        f'  wisead-data query {out} "SELECT source, task, split, count(*) AS n FROM samples '
        'GROUP BY ALL ORDER BY ALL"'
    )
    return lines
