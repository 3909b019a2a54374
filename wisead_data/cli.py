"""The `wisead-data` command: parse, call the library, render. One screen a command."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

from .errors import WiseadError

app = typer.Typer(
    name="wisead-data",
    help="Rebuild the WiseAD driving-VLM corpus from the raw public releases.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help and plain `Error: ...` lines for usage errors
)


class Executor(str, Enum):
    local = "local"
    ray = "ray"


RawOpt = Annotated[Path, typer.Option("--raw", help="Root folder of the raw release.")]
OutOpt = Annotated[Path, typer.Option("--out", help="Corpus folder (created if missing).")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]
WorkersOpt = Annotated[int, typer.Option("--workers", "-w", help="Local worker processes.")]


@contextmanager
def user_errors() -> Iterator[None]:
    """Library errors become one line on stderr and a non-zero exit code; never a traceback."""
    try:
        yield
    except WiseadError as exc:
        typer.echo(f"Error: {exc}", err=True)
        raise typer.Exit(exc.exit_code) from None
    except BrokenPipeError:  # the reader of our output left (e.g. `| head`): leave quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        raise typer.Exit(141) from None
    except OSError as exc:  # the file system refused (permissions, disk full, ...)
        where = f" ({exc.filename})" if exc.filename else ""
        typer.echo(f"Error: {exc.strerror or exc}{where}; check the path and free space", err=True)
        raise typer.Exit(1) from None
    except KeyboardInterrupt:
        typer.echo("Interrupted: rerun the same command to resume.", err=True)
        raise typer.Exit(130) from None


@app.command()
def sources() -> None:
    """List the sources, their tasks and templates, and the raw layout each expects."""
    from .sources import all_sources
    from .templates import load_templates

    with user_errors():
        for src in all_sources():
            refs = ", ".join(t.ref for t in load_templates(src.name).values())
            typer.echo(f"{src.name}")
            typer.echo(f"  tasks:     {', '.join(src.tasks)}")
            typer.echo(f"  splits:    {', '.join(src.splits)}")
            typer.echo(f"  templates: {refs}")
            typer.echo("  raw layout:")
            for line in src.layout.splitlines():
                typer.echo(f"    {line.rstrip()}")


@app.command()
def build(
    source: Annotated[str, typer.Argument(help="Source name (see `wisead-data sources`).")],
    raw: RawOpt,
    out: OutOpt,
    split: Annotated[
        list[str] | None, typer.Option(help="Build only this split (repeatable).")
    ] = None,
    limit: Annotated[int | None, typer.Option(help="Build only the first N clips.")] = None,
    workers: WorkersOpt = 1,
    executor: Annotated[
        Executor, typer.Option(help="local: a process pool; ray: Ray tasks (RAY_ADDRESS).")
    ] = Executor.local,
    shard_size: Annotated[str, typer.Option(help="Target output bytes per shard task.")] = "256MB",
    jpeg_quality: Annotated[int, typer.Option(help="JPEG quality of encoded frames.")] = 95,
    max_side: Annotated[
        int | None, typer.Option(help="Downscale frames to this longer side.")
    ] = None,
    sample: Annotated[
        int | None, typer.Option(help="Build a seeded draw of N samples (e.g. 500 for eval).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the --sample draw.")] = 0,
    num_shards: Annotated[
        int | None,
        typer.Option(help="Split the shard tasks into N slices (e.g. a Slurm array) ..."),
    ] = None,
    shard_index: Annotated[
        int | None, typer.Option(help="... and run only slice I (0 .. N-1).")
    ] = None,
    retry_rejects: Annotated[
        bool,
        typer.Option(help="Rerun shard tasks whose files were missing or corrupt (now fixed)."),
    ] = False,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume/--overwrite", help="Resume from completion markers, or start clean."
        ),
    ] = True,
    stride: Annotated[
        int | None,
        typer.Option(
            help="carla: frames between sample positions.", rich_help_panel="Source options"
        ),
    ] = None,
    val_weathers: Annotated[
        str | None,
        typer.Option(
            help="carla: comma-separated weather ids of the val split (default 12,13,20).",
            rich_help_panel="Source options",
        ),
    ] = None,
    subsets: Annotated[
        str | None,
        typer.Option(
            help="lingoqa: comma-separated subset folders (default action,scenery,evaluation).",
            rich_help_panel="Source options",
        ),
    ] = None,
    drop_no_risk: Annotated[
        bool,
        typer.Option(help="drama: skip records with Risk == No.", rich_help_panel="Source options"),
    ] = False,
    cut_suggestion: Annotated[
        bool,
        typer.Option(
            help="drama: cut suggestions at the first '('.", rich_help_panel="Source options"
        ),
    ] = False,
    quiet: QuietOpt = False,
) -> None:
    """Build one source into the corpus: scan, plan, execute, finalize (resumable)."""
    from .build.pipeline import build as run_build
    from .build.plan import parse_size
    from .report import build_summary, progress_bar

    with user_errors():
        options = {
            "stride": stride,
            "val_weathers": _int_list(val_weathers, "--val-weathers") if val_weathers else None,
            "subsets": [x.strip() for x in subsets.split(",") if x.strip()] if subsets else None,
            "drop_no_risk": drop_no_risk or None,
            "cut_suggestion": cut_suggestion or None,
        }
        with progress_bar(not quiet) as progress:
            result = run_build(
                source,
                raw,
                out,
                workers=workers,
                executor=executor.value,
                overwrite=not resume,
                limit=limit,
                splits=split,
                sample=sample,
                seed=seed,
                shard_size=parse_size(shard_size),
                jpeg_quality=jpeg_quality,
                max_side=max_side,
                options=options,
                num_shards=num_shards,
                shard_index=shard_index,
                retry_rejects=retry_rejects,
                progress=progress,
            )
        for line in build_summary(result):
            typer.echo(line)
        _fail_if_empty(result)


@app.command()
def finalize(
    source: Annotated[str, typer.Argument(help="Source name.")],
    out: OutOpt,
) -> None:
    """Write the manifest of a sliced build once every shard task has its marker."""
    from .build.finalize import finalize_saved
    from .build.pipeline import BuildResult
    from .report import build_summary
    from .sources import get_source

    with user_errors():
        get_source(source)
        manifest = finalize_saved(out, source)
        for line in build_summary(BuildResult(manifest, 0.0, 0, 0, True))[1:]:
            typer.echo(line)
        typer.echo(f"{source}: manifest written ({out / 'manifests' / (source + '.json')})")


CorpusArg = Annotated[Path, typer.Argument(help="Corpus folder (the --out of `build`).")]


@app.command()
def stats(corpus: CorpusArg) -> None:
    """Samples by source, task and split; frames and bytes; rejects and skips by reason."""
    from .corpus.layout import Corpus
    from .corpus.stats import stats_lines

    with user_errors():
        for line in stats_lines(Corpus(corpus)):
            typer.echo(line)


@app.command()
def query(
    corpus: CorpusArg,
    sql: Annotated[
        str, typer.Argument(help="SQL over samples, frames, rejects, shards, manifests.")
    ],
    csv: Annotated[bool, typer.Option("--csv", help="CSV instead of a table.")] = False,
) -> None:
    """Run DuckDB SQL over the corpus views (finished builds only)."""
    from .corpus.layout import Corpus
    from .corpus.query import run_query

    with user_errors():
        columns, rows = run_query(Corpus(corpus), sql)
        if csv:
            import csv as csv_module

            writer = csv_module.writer(sys.stdout, lineterminator="\n")
            writer.writerow(columns)
            writer.writerows(rows)
            return
        from rich.table import Table

        from .report import console

        table = Table(*columns, show_edge=False)
        for row in rows:
            table.add_row(*("NULL" if v is None else str(v)[:200] for v in row))
        console().print(table)
        typer.echo(f"({len(rows)} rows)")


@app.command()
def verify(corpus: CorpusArg) -> None:
    """Check every finished build: checksums, row counts, schemas, counts, frame ids."""
    from .corpus.layout import Corpus
    from .corpus.verify import verify as run_verify
    from .errors import CorpusError

    with user_errors():
        root = Corpus(corpus)
        reports = run_verify(root)
        if not reports:
            raise CorpusError(f"{corpus}: no finished build to verify (no manifests/*.json)")
        for r in reports:
            state = "ok" if not r.problems else f"{len(r.problems)} problem(s)"
            typer.echo(
                f"{r.source}: {state}: {r.files} files, {r.bytes / 1e6:,.1f} MB, "
                f"{r.samples:,} samples, {r.frames:,} frames"
            )
            for problem in r.problems:
                typer.echo(f"  {problem}")
        for source in root.unfinished():
            typer.echo(f"{source}: unfinished build (no manifest), not verified")
        if any(r.problems for r in reports):
            raise typer.Exit(1)


@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", help="Folder for the demo corpus.")] = Path(
        "demo-corpus"
    ),
    workers: WorkersOpt = 1,
    quiet: QuietOpt = False,
) -> None:
    """Build the whole corpus from small synthetic raw releases in the real layouts."""
    from .report import progress_bar
    from .synthetic.demo import run_demo

    with user_errors():
        with progress_bar(not quiet) as progress:
            lines = run_demo(out, workers=workers, progress=progress)
        for line in lines:
            typer.echo(line)


def _fail_if_empty(result: object) -> None:
    """A build that made no sample almost always read the wrong folder: say so, exit 1."""
    from .build.pipeline import BuildResult
    from .errors import RawLayoutError

    assert isinstance(result, BuildResult)
    m = result.manifest
    if m is None or m.counts.samples_total or not m.counts.input:
        return
    reason, n = max(m.counts.rejects.items(), key=lambda kv: kv[1], default=("", 0))
    why = f"{n} of {m.counts.input} candidates rejected as {reason}" if n else "all skipped"
    raise RawLayoutError(
        f"no {m.source} sample was built ({why}); the manifest records it, but check that --raw "
        "is the complete release (`wisead-data sources` shows its layout) and the rejects "
        f'(`wisead-data query CORPUS "SELECT reason, detail FROM rejects LIMIT 5"`)'
    )


def _int_list(text: str, flag: str) -> list[int]:
    from .errors import UsageError

    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        message = f"{flag} {text!r}: expected comma-separated integers, e.g. 12,13,20"
        raise UsageError(message) from None


def main() -> None:
    app()
