"""The CLI: exact output lines, one-line errors with exit codes, never a traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from typer.testing import CliRunner

from wisead_data.cli import app

runner = CliRunner()


def _run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_sources_lists_every_source_with_tasks_templates_and_layout() -> None:
    code, out, _ = _run("sources")
    assert code == 0
    assert "drama\n  tasks:     risk, suggestion\n  splits:    train\n" in out
    assert "  templates: drama.risk@1, drama.suggestion@1\n" in out
    assert "combined/titan/clip_<n>_<frame>/{frame_<frame>.png, movie.gif}" in out
    assert "lingoqa\n  tasks:     action, scenery, eval\n" in out


def test_build_prints_the_summary(drama_raw: Path, tmp_path: Path) -> None:
    code, out, err = _run("build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path))
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0] == "drama: built 1 shard task(s)"
    assert lines[1:5] == [
        "  raw records 15; candidates 30 = 19 samples + 11 rejects + 0 skipped",
        "  samples  risk         train         10",
        "  samples  suggestion   train          9",
        "  samples  total                      19",
    ]
    assert lines[5].startswith("  frames                          44  (")
    assert lines[6:11] == [
        "  rejected bad_record                  2",
        "  rejected corrupt_video               2",
        "  rejected missing_video               2",
        "  rejected no_answer                   3",
        "  rejected path_escape                 2",
    ]
    assert lines[11].startswith("  time ") and "samples/s" in lines[11]
    code, out, _ = _run("build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path))
    assert code == 0 and out.splitlines()[0] == "drama: up to date (nothing to do)"


def test_unknown_source_is_a_usage_error(tmp_path: Path) -> None:
    code, out, err = _run("build", "nosuch", "--raw", str(tmp_path), "--out", str(tmp_path))
    assert code == 2
    assert err == "Error: unknown source 'nosuch'; expected one of: carla, lingoqa, drama\n"


def test_missing_raw_folder_is_one_line(tmp_path: Path) -> None:
    raw = tmp_path / "nope"
    code, _, err = _run("build", "drama", "--raw", str(raw), "--out", str(tmp_path / "c"))
    assert code == 1
    assert err == (
        f"Error: {raw}: raw drama release not found (no such folder); point --raw at the "
        "release root (`wisead-data sources` shows the layout drama expects)\n"
    )


def test_overwrite_with_a_mistyped_raw_keeps_the_finished_build(
    drama_raw: Path, tmp_path: Path
) -> None:
    assert _run("build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path))[0] == 0
    before = (tmp_path / "manifests" / "drama.json").read_text()
    code, _, err = _run(
        "build", "drama", "--raw", str(tmp_path / "typo"), "--out", str(tmp_path), "--overwrite"
    )
    assert code == 1 and "raw drama release not found" in err
    assert (tmp_path / "manifests" / "drama.json").read_text() == before
    assert list((tmp_path / "samples" / "drama" / "train").glob("part-*.parquet"))


def test_out_is_a_file_and_bad_max_side(drama_raw: Path, tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("")
    code, _, err = _run("build", "drama", "--raw", str(drama_raw), "--out", str(afile))
    assert (code, err) == (
        2,
        f"Error: --out {afile}: is a file; expected a corpus folder (or a new path)\n",
    )
    code, _, err = _run(
        "build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path / "c"), "--max-side", "-5"
    )
    assert (code, err) == (2, "Error: --max-side -5: expected a positive number of pixels\n")


def _build_lingoqa(raw: Path, tmp_path: Path, *args: str) -> tuple[int, str, str]:
    return _run("build", "lingoqa", "--raw", str(raw), "--out", str(tmp_path / "c"), *args)


def test_subsets_option_reaches_lingoqa(lingoqa_raw: Path, tmp_path: Path) -> None:
    code, out, err = _build_lingoqa(lingoqa_raw, tmp_path, "--subsets", "evaluation")
    assert code == 0, err
    assert json.loads((tmp_path / "c" / "manifests" / "lingoqa.json").read_text())["config"][
        "options"
    ] == {"subsets": ["evaluation"]}
    assert "  samples  eval         val" in out and "action" not in out


def test_option_of_another_source_is_refused(drama_raw: Path, tmp_path: Path) -> None:
    code, _, err = _run(
        "build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path), "--stride", "5"
    )
    assert code == 2
    assert err == (
        "Error: --stride does not apply to source 'drama' (its options: "
        "--drop-no-risk, --cut-suggestion)\n"
    )


def test_bad_shard_size_and_split(drama_raw: Path, tmp_path: Path) -> None:
    base = ["build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path)]
    code, _, err = _run(*base, "--shard-size", "big")
    assert (code, err) == (
        2,
        "Error: --shard-size 'big' is not a size; expected e.g. 256MB, 1GB or 500000000\n",
    )
    code, _, err = _run(*base, "--split", "val")
    assert (code, err) == (2, "Error: --split val: drama has splits train\n")


def test_corrupt_annotations_error_names_the_file(tmp_path: Path) -> None:
    (tmp_path / "integrated_output_v2.json").write_text("[{")
    code, _, err = _run("build", "drama", "--raw", str(tmp_path), "--out", str(tmp_path / "c"))
    assert code == 1
    assert err.startswith(f"Error: {tmp_path / 'integrated_output_v2.json'}: unreadable JSON (")
    assert err.endswith("expected the release's list of records\n")
    assert "Traceback" not in err and err.count("\n") == 1


def test_resume_refusal_through_the_cli(drama_raw: Path, tmp_path: Path) -> None:
    base = ["build", "drama", "--raw", str(drama_raw), "--out", str(tmp_path)]
    assert _run(*base)[0] == 0
    code, _, err = _run(*base, "--jpeg-quality", "70")
    assert code == 1
    assert err == (
        "Error: the corpus already holds a drama build with another config (jpeg_quality 95 -> "
        "70); rerun with --overwrite to rebuild it, or repeat the earlier options to resume\n"
    )
    code, out, _ = _run(*base, "--jpeg-quality", "70", "--overwrite")
    assert code == 0 and out.startswith("drama: built 1 shard task(s)\n")
    m = json.loads((tmp_path / "manifests" / "drama.json").read_text())
    assert m["config"]["jpeg_quality"] == 70


def test_demo_builds_every_source(tmp_path: Path) -> None:
    code, out, err = _run("demo", "--out", str(tmp_path / "demo"), "-q")
    assert code == 0, err
    lines = out.splitlines()
    assert lines[0].split() == ["source", "samples", "frames", "rejects", "skipped", "seconds"]
    built = {
        line.split()[0]: line.split()[1:5]
        for line in lines[1:]
        if line[:1].isalpha() and not line.startswith("corpus")
    }
    assert built["drama"] == ["19", "44", "11", "0"]
    assert set(built) >= {"drama", "lingoqa"}
    for source in built:
        assert (tmp_path / "demo" / "manifests" / f"{source}.json").is_file()


def test_help_imports_no_heavy_library() -> None:
    code = (
        "import sys\n"
        "from typer.testing import CliRunner\n"
        "from wisead_data.cli import app\n"
        "assert CliRunner().invoke(app, ['--help']).exit_code == 0\n"
        "assert CliRunner().invoke(app, ['build', '--help']).exit_code == 0\n"
        "heavy = ['duckdb', 'datasets', 'torch', 'ray', 'pyarrow', 'cv2', 'pandas']\n"
        "print(sorted(m for m in heavy if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout == "[]\n"


def test_closed_output_pipe_exits_quietly() -> None:
    """`wisead-data sources | head -c 1` style: the reader leaves; no traceback, no message."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "wisead_data", "sources"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    err = proc.stderr.read()
    proc.stderr.close()
    assert proc.wait() == 141
    assert err == b""


def test_a_build_that_makes_no_sample_says_so(tmp_path: Path) -> None:
    """Annotations without their clips (a forgotten `combined/`): a manifest, but exit 1."""
    from wisead_data.synthetic.drama import make_release

    make_release(tmp_path / "raw")
    import shutil

    shutil.rmtree(tmp_path / "raw" / "combined")
    code, out, err = _run(
        "build", "drama", "--raw", str(tmp_path / "raw"), "--out", str(tmp_path / "c")
    )
    assert code == 1
    assert out.splitlines()[1] == (
        "  raw records 15; candidates 30 = 0 samples + 30 rejects + 0 skipped"
    )
    assert err == (
        "Error: no drama sample was built (23 of 30 candidates rejected as missing_video); the "
        "manifest records it, but check that --raw is the complete release (`wisead-data "
        'sources` shows its layout) and the rejects (`wisead-data query CORPUS "SELECT reason, '
        'detail FROM rejects LIMIT 5"`)\n'
    )


def test_demo_refuses_a_real_corpus(drama_corpus: Path) -> None:
    code, _, err = _run("demo", "--out", str(drama_corpus), "-q")
    assert code == 2
    assert err == (
        f"Error: --out {drama_corpus}: holds files and is not a demo corpus (no _raw/ folder); "
        "the demo rebuilds every source there from synthetic data: choose a new folder\n"
    )
    assert (drama_corpus / "manifests" / "drama.json").is_file()


def test_limit_counts_clips_of_the_selected_split(lingoqa_raw: Path, tmp_path: Path) -> None:
    code, out, err = _build_lingoqa(lingoqa_raw, tmp_path, "--split", "val", "--limit", "1")
    assert code == 0, err
    assert "  samples  eval         val" in out


def test_sample_larger_than_the_pool_says_so(lingoqa_raw: Path, tmp_path: Path) -> None:
    code, out, err = _build_lingoqa(lingoqa_raw, tmp_path, "--sample", "500", "--seed", "3")
    assert code == 0, err
    line = next(x for x in out.splitlines() if x.startswith("  sample: "))
    assert (
        line == "  sample: 14 drawn (seed 3) of 14 candidates, 12 built; fewer than the 500 asked"
    )


def test_file_system_refusal_is_one_line(drama_raw: Path, tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("")
    code, _, err = _run("build", "drama", "--raw", str(drama_raw), "--out", str(afile / "c"))
    assert code == 1
    assert err.startswith("Error: Not a directory (")
    assert err.endswith("); check the path and free space\n") and err.count("\n") == 1


def test_interrupted_build_says_how_to_resume(drama_raw: Path, tmp_path: Path) -> None:
    """Ctrl-C mid-build: exit 130, one line, and the same command then resumes."""
    import os
    import signal
    import time

    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import time\nimport wisead_data.build.execute as ex\n_orig = ex.run_clip\n"
        "def _slow(clip, ctx):\n    time.sleep(0.1)\n    return _orig(clip, ctx)\n"
        "ex.run_clip = _slow\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), *sys.path]))
    out = tmp_path / "c"
    args = [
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
        "-q",
    ]
    proc = subprocess.Popen(
        args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    markers = out / "_work" / "drama" / "markers"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (markers.is_dir() and any(markers.iterdir())):
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert (proc.returncode, stderr) == (130, "Interrupted: rerun the same command to resume.\n")
    rerun = subprocess.run(args, capture_output=True, text=True)
    assert rerun.returncode == 0 and ", reused " in rerun.stdout.splitlines()[0]
