"""`--executor ray`: the same shard tasks as Ray tasks give the same files as the local pool."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from tests.conftest import manifest
from wisead_data.build.pipeline import build
from wisead_data.cli import app


def test_ray_and_local_give_identical_files(drama_raw: Path, tmp_path: Path) -> None:
    local = build("drama", drama_raw, tmp_path / "local", workers=2, shard_size=1)
    result = CliRunner().invoke(
        app,
        [
            "build",
            "drama",
            "--raw",
            str(drama_raw),
            "--out",
            str(tmp_path / "ray"),
            "--executor",
            "ray",
            "--workers",
            "2",
            "--shard-size",
            "1",
            "-q",
        ],
    )
    assert result.exit_code == 0, result.stderr
    n_tasks = json.loads((tmp_path / "local" / "_work/drama/plan.json").read_text())["shards"]
    assert result.stdout.startswith(f"drama: built {n_tasks} shard task(s)\n")
    ray_m = manifest(tmp_path / "ray", "drama")
    assert ray_m["shards"] == local.manifest.shards  # paths, rows, bytes, sha256
    assert ray_m["config_hash"] == local.manifest.config_hash  # the executor is not config


def test_unknown_executor_is_a_usage_error(drama_raw: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path), "--executor", "dask"],
    )
    assert result.exit_code == 2
    assert result.stderr.splitlines()[-1] == (
        "Error: Invalid value for '--executor': Value error, 'dask' is not one of 'local', 'ray'."
    )
