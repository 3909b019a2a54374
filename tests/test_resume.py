"""Resumability and determinism: kill mid-way and rerun; worker counts; changed configs."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import manifest, rows
from wisead_data.build.pipeline import build
from wisead_data.errors import ResumeError
from wisead_data.synthetic.drama import make_release


@pytest.fixture(scope="module")
def big_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("drama-big") / "raw"
    make_release(root, seed=1, extra_clips=24)
    return root


def _content(corpus: Path, source: str = "drama") -> dict[str, object]:
    """Everything a user reads from a build, minus the creation time."""
    m = manifest(corpus, source)
    return {
        "samples": sorted(rows(corpus, "samples", source), key=lambda r: r["id"]),
        "frames": sorted(rows(corpus, "frames", source), key=lambda r: r["frame_id"]),
        "rejects": rows(corpus, "rejects", source),
        "shards": m["shards"],
        "counts": m["counts"],
        "plan_hash": m["plan_hash"],
    }


def test_one_and_two_workers_give_identical_files(big_raw: Path, tmp_path: Path) -> None:
    one = build("drama", big_raw, tmp_path / "one", workers=1, shard_size=1)
    two = build("drama", big_raw, tmp_path / "two", workers=2, shard_size=1)
    assert len(one.manifest.shards) > 10  # one clip per shard task: many parts
    assert one.manifest.shards == two.manifest.shards  # same paths, rows, bytes, sha256
    assert _content(tmp_path / "one") == _content(tmp_path / "two")


def test_shard_size_changes_files_not_rows(big_raw: Path, tmp_path: Path) -> None:
    build("drama", big_raw, tmp_path / "small", shard_size=1)
    build("drama", big_raw, tmp_path / "large")
    small, large = _content(tmp_path / "small"), _content(tmp_path / "large")
    for key in ("samples", "frames", "rejects", "counts"):
        assert small[key] == large[key]


_SLOW_SITE = """
import time
import wisead_data.build.execute as ex
_orig = ex.run_clip
def _slow(clip, ctx):
    time.sleep(0.05)
    return _orig(clip, ctx)
ex.run_clip = _slow
"""


def _children(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True)
    return {int(x) for x in out.stdout.split()}


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.parametrize("workers", [1, 2])
def test_killed_build_resumes_to_the_uninterrupted_result(
    big_raw: Path, tmp_path: Path, workers: int
) -> None:
    """kill -9 mid-way (every clip made slow by a sitecustomize that worker processes load too),
    then the same command again: it finishes the rest and equals an uninterrupted build."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(_SLOW_SITE)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), *sys.path]))
    out = tmp_path / "killed"
    args = [
        "build",
        "drama",
        "--raw",
        str(big_raw),
        "--out",
        str(out),
        "--shard-size",
        "1",
        "-q",
        "--workers",
        str(workers),
    ]
    proc = subprocess.Popen([sys.executable, "-m", "wisead_data", *args], env=env)
    markers = out / "_work" / "drama" / "markers"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if markers.is_dir() and len(list(markers.glob("*.json"))) >= 3:
            break
        time.sleep(0.01)
    workers_pids = _children(proc.pid)
    if workers > 1:  # the pool's processes (and Python's resource tracker)
        assert len(workers_pids) >= workers, workers_pids
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    plan = json.loads((out / "_work" / "drama" / "plan.json").read_text())
    done = len(list(markers.glob("*.json")))
    assert 3 <= done < plan["shards"], "the build was not killed mid-way"
    assert not (out / "manifests" / "drama.json").exists()  # no manifest: no finished build
    deadline = time.monotonic() + 10  # worker processes leave with their parent
    while any(_alive(p) for p in workers_pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in workers_pids if _alive(p)]

    rerun = subprocess.run(
        [sys.executable, "-m", "wisead_data", *args], capture_output=True, text=True
    )
    assert rerun.returncode == 0, rerun.stderr
    m = re.match(r"drama: built (\d+) shard task\(s\), reused (\d+)\n", rerun.stdout)
    assert m, rerun.stdout
    built_now, reused = int(m.group(1)), int(m.group(2))
    assert built_now + reused == plan["shards"] and reused >= done and built_now >= 1
    assert not list(out.rglob("*.tmp"))
    build("drama", big_raw, tmp_path / "whole", shard_size=1)
    assert _content(out) == _content(tmp_path / "whole")


def test_rerun_is_up_to_date_and_lost_marker_reruns_one_shard(
    big_raw: Path, tmp_path: Path
) -> None:
    first = build("drama", big_raw, tmp_path, shard_size=1)
    again = build("drama", big_raw, tmp_path, shard_size=1)
    assert again.up_to_date and again.shards_run == 0
    (tmp_path / "manifests" / "drama.json").unlink()
    (tmp_path / "_work" / "drama" / "markers" / "part-00002.json").unlink()
    (tmp_path / "_work" / "drama" / "scan-rejects.parquet").unlink()  # rewritten on resume
    third = build("drama", big_raw, tmp_path, shard_size=1)
    n_shards = json.loads((tmp_path / "_work" / "drama" / "plan.json").read_text())["shards"]
    assert (third.shards_run, third.shards_reused) == (1, n_shards - 1)
    assert third.manifest.shards == first.manifest.shards


def test_changed_config_is_refused_with_the_difference(drama_raw: Path, tmp_path: Path) -> None:
    build("drama", drama_raw, tmp_path)
    with pytest.raises(ResumeError) as err:
        build("drama", drama_raw, tmp_path, jpeg_quality=80, options={"drop_no_risk": True})
    assert str(err.value) == (
        "the corpus already holds a drama build with another config (jpeg_quality 95 -> 80; "
        "options.drop_no_risk false -> true); rerun with --overwrite to rebuild it, or repeat "
        "the earlier options to resume"
    )
    rebuilt = build("drama", drama_raw, tmp_path, jpeg_quality=80, overwrite=True)
    assert rebuilt.manifest.config["jpeg_quality"] == 80


def test_changed_release_is_refused(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    make_release(raw, extra_clips=0)
    build("drama", raw, tmp_path / "corpus")
    records = json.loads((raw / "integrated_output_v2.json").read_text())
    records[0]["Caption"] = "An edited caption."
    (raw / "integrated_output_v2.json").write_text(json.dumps(records))
    with pytest.raises(ResumeError, match="raw drama release differs from the one the saved plan"):
        build("drama", raw, tmp_path / "corpus")


def test_a_release_changed_only_in_rejected_records_is_refused(tmp_path: Path) -> None:
    """A new record that the scan rejects changes no clip task, but it changes the counts."""
    raw = tmp_path / "raw"
    make_release(raw, extra_clips=0)
    build("drama", raw, tmp_path / "corpus")
    records = json.loads((raw / "integrated_output_v2.json").read_text())
    records.append({"s3_fileUrl": "x"})  # bad_record: missing keys
    (raw / "integrated_output_v2.json").write_text(json.dumps(records))
    with pytest.raises(ResumeError, match="raw drama release differs"):
        build("drama", raw, tmp_path / "corpus")


def test_seed_without_sample_is_not_config(drama_raw: Path, tmp_path: Path) -> None:
    first = build("drama", drama_raw, tmp_path)
    again = build("drama", drama_raw, tmp_path, seed=1)  # no draw: the seed changes nothing
    assert again.up_to_date and again.manifest.config_hash == first.manifest.config_hash


def test_foreign_output_without_plan_is_refused(drama_raw: Path, tmp_path: Path) -> None:
    (tmp_path / "samples" / "drama").mkdir(parents=True)
    with pytest.raises(ResumeError, match="without a saved plan .* --overwrite"):
        build("drama", drama_raw, tmp_path)


def test_two_workers_from_a_script_read_on_stdin(drama_raw: Path, tmp_path: Path) -> None:
    """`python - < build.py`: spawned workers must not try to re-run a `<stdin>` main script."""
    script = (
        "from wisead_data.build.pipeline import build\n"
        f"r = build('drama', {str(drama_raw)!r}, {str(tmp_path)!r}, workers=2, shard_size=1)\n"
        "print(r.manifest.counts.samples_total)\n"
    )
    done = subprocess.run([sys.executable, "-"], input=script, capture_output=True, text=True)
    assert (done.returncode, done.stdout, done.stderr) == (0, "19\n", "")


def test_retry_rejects_after_a_file_is_restored(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    make_release(raw, extra_clips=0)
    gif = raw / "combined/titan/clip_305_000786/movie.gif"
    saved = gif.read_bytes()
    gif.unlink()  # missing at the first build
    first = build("drama", raw, tmp_path / "corpus", shard_size=1)
    assert first.manifest is not None and first.manifest.counts.rejects["missing_video"] == 4
    gif.write_bytes(saved)  # restored
    assert build("drama", raw, tmp_path / "corpus", shard_size=1).up_to_date  # plain resume
    again = build("drama", raw, tmp_path / "corpus", shard_size=1, retry_rejects=True)
    assert again.manifest is not None
    assert again.manifest.counts.rejects["missing_video"] == 2
    assert again.manifest.counts.samples_total == first.manifest.counts.samples_total + 2
    # only the shard tasks that had execution rejects ran again
    n_rejecting = sum(
        1
        for m in (tmp_path / "corpus/_work/drama/markers").glob("*.json")
        if json.loads(m.read_text())["rejects"]
    )
    assert again.shards_run == n_rejecting + 1  # + the clip that is now whole
    build("drama", raw, tmp_path / "fresh", shard_size=1)
    assert _content(tmp_path / "corpus") == _content(tmp_path / "fresh")


def test_carla_routes_scanned_in_parallel_give_the_same_build(tmp_path: Path) -> None:
    from wisead_data.build.executors import scan_all
    from wisead_data.sources.carla import CarlaOptions, CarlaSource
    from wisead_data.synthetic.carla import make_release as make_carla

    raw = tmp_path / "raw"
    make_carla(raw, seed=3)
    src = CarlaSource()
    assert len(src.scan_units(raw, CarlaOptions())) >= 4  # enough routes for 2 workers
    one = sorted(scan_all(src, raw, CarlaOptions(), 1), key=lambda s: s.clip_id)
    two = sorted(scan_all(src, raw, CarlaOptions(), 2), key=lambda s: s.clip_id)
    assert [repr(s) for s in one] == [repr(s) for s in two]
    a = build("carla", raw, tmp_path / "a", workers=1, shard_size=1)
    b = build("carla", raw, tmp_path / "b", workers=2, shard_size=1)
    assert a.manifest and b.manifest
    assert (a.manifest.plan_hash, a.manifest.shards, a.manifest.notes) == (
        b.manifest.plan_hash,
        b.manifest.shards,
        b.manifest.notes,
    )
