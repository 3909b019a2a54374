"""Sliced builds (`--num-shards N --shard-index I`, e.g. a Slurm array) and `finalize`."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.conftest import manifest, rows
from wisead_data.build.finalize import finalize_saved
from wisead_data.build.pipeline import build
from wisead_data.cli import app
from wisead_data.errors import CorpusError, UsageError

runner = CliRunner()


def _same_build(a: Path, b: Path) -> None:
    ma, mb = manifest(a, "drama"), manifest(b, "drama")
    assert ma["shards"] == mb["shards"] and ma["counts"] == mb["counts"]
    for table in ("samples", "frames", "rejects"):
        assert rows(a, table, "drama") == rows(b, table, "drama")


def test_slices_in_any_order_equal_one_build(drama_raw: Path, tmp_path: Path) -> None:
    whole = tmp_path / "whole"
    build("drama", drama_raw, whole, shard_size=1)
    sliced = tmp_path / "sliced"
    n_shards = json.loads((whole / "_work/drama/plan.json").read_text())["shards"]
    results = [
        build("drama", drama_raw, sliced, shard_size=1, num_shards=3, shard_index=i) for i in (2, 0)
    ]
    assert [r.manifest for r in results] == [None, None]
    assert results[1].missing == [f"part-{i:05d}" for i in range(n_shards) if i % 3 == 1]
    assert not (sliced / "manifests" / "drama.json").exists()
    with pytest.raises(
        CorpusError,
        match=rf"drama: {len(results[1].missing)} of {n_shards} "
        r"shard tasks have no completion marker \(part-00001",
    ):
        finalize_saved(sliced, "drama")
    last = build("drama", drama_raw, sliced, shard_size=1, num_shards=3, shard_index=1)
    assert last.manifest is not None  # the slice that completes the set writes the manifest
    assert last.shards_run == len([i for i in range(n_shards) if i % 3 == 1])
    _same_build(whole, sliced)
    # finalize from what was saved (no rescan) gives the same manifest again
    (sliced / "manifests" / "drama.json").unlink()
    again = finalize_saved(sliced, "drama")
    assert again.shards == last.manifest.shards and again.counts == last.manifest.counts


def test_slice_options_are_checked(drama_raw: Path, tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="--num-shards and --shard-index go together"):
        build("drama", drama_raw, tmp_path, num_shards=2)
    with pytest.raises(UsageError, match=r"--shard-index 2: expected 0 \.\. 1 for --num-shards 2"):
        build("drama", drama_raw, tmp_path, num_shards=2, shard_index=2)
    with pytest.raises(UsageError, match="--overwrite cannot go with --shard-index"):
        build("drama", drama_raw, tmp_path, num_shards=2, shard_index=0, overwrite=True)


def test_cli_slice_and_finalize(drama_raw: Path, tmp_path: Path) -> None:
    base = [
        "build",
        "drama",
        "--raw",
        str(drama_raw),
        "--out",
        str(tmp_path),
        "--shard-size",
        "1",
        "--num-shards",
        "2",
    ]
    result = runner.invoke(app, [*base, "--shard-index", "0"])
    assert result.exit_code == 0
    lines = result.stdout.splitlines()
    assert lines[0].startswith("slice done: built ")
    assert "shard task(s) of other slices unfinished (part-00001" in lines[1]
    result = runner.invoke(app, ["finalize", "drama", "--out", str(tmp_path)])
    assert result.exit_code == 1
    assert result.stderr.startswith("Error: drama: ") and "no completion marker" in result.stderr
    assert runner.invoke(app, [*base, "--shard-index", "1"]).exit_code == 0
    (tmp_path / "manifests" / "drama.json").unlink()
    result = runner.invoke(app, ["finalize", "drama", "--out", str(tmp_path)])
    assert result.exit_code == 0
    assert result.stdout.splitlines()[0] == (
        "  raw records 15; candidates 30 = 19 samples + 11 rejects + 0 skipped"
    )
    assert result.stdout.splitlines()[-1] == (
        f"drama: manifest written ({tmp_path / 'manifests' / 'drama.json'})"
    )


def test_finalize_without_a_plan(tmp_path: Path) -> None:
    result = runner.invoke(app, ["finalize", "drama", "--out", str(tmp_path)])
    assert result.exit_code == 1
    assert result.stderr == (
        f"Error: {tmp_path / '_work/drama/plan.json'}: no saved drama plan; run `wisead-data "
        f"build drama --raw DIR --out {tmp_path}` (or its slices with --num-shards N "
        "--shard-index I) first\n"
    )


def test_seeded_sample_draw(drama_raw: Path, tmp_path: Path) -> None:
    a = build("drama", drama_raw, tmp_path / "a", sample=6, seed=7)
    b = build("drama", drama_raw, tmp_path / "b", sample=6, seed=7, workers=2, shard_size=1)
    c = build("drama", drama_raw, tmp_path / "c", sample=6, seed=8)
    assert a.manifest and b.manifest and c.manifest
    drawn = a.manifest.sample
    assert drawn is not None and (drawn["n"], drawn["seed"], len(drawn["ids"])) == (6, 7, 6)
    assert drawn == b.manifest.sample and drawn["ids"] != c.manifest.sample["ids"]
    assert drawn["ids"] == sorted(drawn["ids"])
    built = {r["id"] for r in rows(tmp_path / "a", "samples", "drama")}
    rejected = {r["sample_id"] for r in rows(tmp_path / "a", "rejects", "drama")}
    # every drawn id was built or rejected at execution (a corrupt or missing GIF)
    assert built <= set(drawn["ids"]) and set(drawn["ids"]) <= built | rejected
    counts = a.manifest.counts
    full = build("drama", drama_raw, tmp_path / "full").manifest
    assert full is not None
    scan_built = (
        full.counts.samples_total
        + full.counts.rejects.get("corrupt_video", 0)
        + (full.counts.rejects.get("missing_video", 0))
    )
    assert counts.skipped == {"not_sampled": scan_built - 6}
    assert counts.input == full.counts.input == 30
    with pytest.raises(UsageError, match="--sample 0: expected a positive number of samples"):
        build("drama", drama_raw, tmp_path / "d", sample=0)


def test_only_temp_files_of_dead_writers_on_this_host_are_stale(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    from wisead_data.build.shards import _HOST, stale_temp_files, temp_path

    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    mine = temp_path(tmp_path / "part-00000.parquet")
    assert mine.name == f".part-00000.parquet.{_HOST}.{os.getpid()}.tmp"
    killed = tmp_path / "sub" / f".part-00001.parquet.{_HOST}.{dead}.tmp"
    remote = tmp_path / f".part-00002.parquet.otherhost.{dead}.tmp"
    for p in (mine, killed, remote):
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"")
    assert stale_temp_files(tmp_path) == [killed]


def test_concurrent_slices_equal_one_build(drama_raw: Path, tmp_path: Path) -> None:
    """A Slurm array: all slices start at once, each slowed down so that they overlap."""
    import os
    import subprocess
    import sys

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import time\nimport wisead_data.build.execute as ex\n_orig = ex.run_clip\n"
        "def _slow(clip, ctx):\n    time.sleep(0.05)\n    return _orig(clip, ctx)\n"
        "ex.run_clip = _slow\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), *sys.path]))
    out = tmp_path / "sliced"
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "wisead_data",
                "build",
                "drama",
                "--raw",
                str(drama_raw),
                "--out",
                str(out),
                "--shard-size",
                "1",
                "--num-shards",
                "3",
                "--shard-index",
                str(i),
                "-q",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(3)
    ]
    results = [p.communicate(timeout=120) + (p.returncode,) for p in procs]
    assert [r[2] for r in results] == [0, 0, 0], [r[1] for r in results]
    assert any(r[0].startswith("drama: built") for r in results)  # someone finalized
    whole = tmp_path / "whole"
    build("drama", drama_raw, whole, shard_size=1)
    _same_build(whole, out)
    assert not list(out.rglob("*.tmp"))


def test_a_zombie_writer_counts_as_dead(tmp_path: Path) -> None:
    """In a container whose init never reaps, a killed worker lingers as a zombie."""
    import subprocess
    import time

    from wisead_data.build.shards import _HOST, stale_temp_files

    proc = subprocess.Popen(["true"])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:  # exited but not yet waited for: a zombie
        state = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[-1].split()[0]
        if state == "Z":
            break
        time.sleep(0.01)
    tmp = tmp_path / f".part-00000.parquet.{_HOST}.{proc.pid}.tmp"
    tmp.write_bytes(b"")
    try:
        assert stale_temp_files(tmp_path) == [tmp]
    finally:
        proc.wait()


def test_split_selection_counts_the_rest_as_skipped(tmp_path: Path) -> None:
    from wisead_data.synthetic.lingoqa import make_release as make_lingoqa

    make_lingoqa(tmp_path / "raw")
    full = build("lingoqa", tmp_path / "raw", tmp_path / "full").manifest
    val = build("lingoqa", tmp_path / "raw", tmp_path / "val", splits=["val"]).manifest
    assert full and val
    assert val.counts.samples == {"eval": full.counts.samples["eval"]}
    train_candidates = sum(full.counts.samples[t]["train"] for t in ("action", "scenery")) + sum(
        1 for r in rows(tmp_path / "full", "rejects", "lingoqa") if r["split"] == "train"
    )
    assert val.counts.skipped == {"split_not_selected": train_candidates}
    assert val.counts.input == full.counts.input
    assert {r["split"] for r in rows(tmp_path / "val", "rejects", "lingoqa")} == {"val"}
