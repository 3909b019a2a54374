"""Reading a corpus: `stats`, `query` and `verify`, including the damage verify must find."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from wisead_data.cli import app

runner = CliRunner()


@pytest.fixture()
def corpus(drama_corpus: Path, tmp_path: Path) -> Path:
    """A private copy of the DRAMA corpus that a test may damage."""
    out = tmp_path / "corpus"
    shutil.copytree(drama_corpus, out)
    return out


def _run(*args: str) -> tuple[int, str, str]:
    result = runner.invoke(app, list(args))
    return result.exit_code, result.stdout, result.stderr


def test_stats_reads_the_manifests(corpus: Path) -> None:
    code, out, _ = _run("stats", str(corpus))
    assert code == 0
    lines = out.splitlines()
    assert lines[:3] == [
        "source    task         split    samples",
        "drama     risk         train         10",
        "drama     suggestion   train          9",
    ]
    assert "  drama rejected no_answer: 3" in lines
    assert lines[-1].startswith("total: 19 samples, 44 frames, ")


def test_query_views_and_csv(corpus: Path) -> None:
    code, out, _ = _run(
        "query",
        str(corpus),
        "SELECT task, count(*) AS n FROM samples GROUP BY task ORDER BY task",
        "--csv",
    )
    assert (code, out) == (0, "task,n\nrisk,10\nsuggestion,9\n")
    code, out, _ = _run(
        "query",
        str(corpus),
        'SELECT "table", sum(rows) AS n FROM shards GROUP BY ALL ORDER BY 1',
        "--csv",
    )
    assert out == "table,n\nframes,44\nrejects,11\nsamples,19\n"
    code, out, _ = _run(
        "query", str(corpus), "SELECT samples, frames, rejects FROM manifests", "--csv"
    )
    assert out == "samples,frames,rejects\n19,44,11\n"
    code, out, _ = _run("query", str(corpus), "SELECT count(*) AS n FROM rejects", "--csv")
    assert out == "n\n11\n"
    code, out, _ = _run("query", str(corpus), "SELECT count(*) AS n FROM samples")
    assert code == 0 and out.endswith("(1 rows)\n") and "19" in out


def test_query_reads_only_finished_builds(corpus: Path) -> None:
    stray = corpus / "samples" / "drama" / "train" / "part-09999.parquet"
    shutil.copy(corpus / "samples" / "drama" / "train" / "part-00000.parquet", stray)
    code, out, _ = _run("query", str(corpus), "SELECT count(*) AS n FROM samples", "--csv")
    assert out == "n\n19\n"  # the stray copy is not part of the corpus


def test_query_error_is_one_line(corpus: Path) -> None:
    code, _, err = _run("query", str(corpus), "SELECT nope FROM samples")
    assert code == 2
    assert err.startswith('Error: query failed: Binder Error: Referenced column "nope" not found')
    assert err.endswith("; the views are samples, frames, rejects, shards, manifests\n")


def test_verify_passes_on_a_good_build(corpus: Path) -> None:
    code, out, _ = _run("verify", str(corpus))
    assert code == 0
    assert out.startswith("drama: ok: 3 files, ")
    assert out.endswith(" MB, 19 samples, 44 frames\n")


def test_verify_finds_a_flipped_byte_a_missing_and_a_stray_file(corpus: Path) -> None:
    part = corpus / "frames" / "drama" / "part-00000.parquet"
    data = bytearray(part.read_bytes())
    data[len(data) // 2] ^= 0xFF
    part.write_bytes(bytes(data))
    (corpus / "rejects" / "drama.parquet").unlink()
    shutil.copy(
        corpus / "samples/drama/train/part-00000.parquet",
        corpus / "samples/drama/train/part-00007.parquet",
    )
    code, out, _ = _run("verify", str(corpus))
    assert code == 1
    assert out.splitlines()[1:] == [
        "  frames/drama/part-00000.parquet: sha256 differs from the manifest",
        "  rejects/drama.parquet: listed in the manifest but missing",
        "  samples/drama/train/part-00007.parquet: not listed in the manifest (a stray file)",
    ]
    assert out.startswith("drama: 3 problem(s): 2 files, ")


def _rewrite(corpus: Path, rel: str, table: pa.Table) -> None:
    """Replace a part and its manifest entry consistently (a forged, self-consistent file)."""
    pq.write_table(table, corpus / rel)
    data = (corpus / rel).read_bytes()
    path = corpus / "manifests" / "drama.json"
    m = json.loads(path.read_text())
    for s in m["shards"]:
        if s["path"] == rel:
            s.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest(), rows=table.num_rows)
    path.write_text(json.dumps(m))


def test_verify_finds_unresolved_frame_ids_and_wrong_counts(corpus: Path) -> None:
    rel = "samples/drama/train/part-00000.parquet"
    table = pq.read_table(corpus / rel)
    rows = table.to_pylist()
    rows[0]["frame_ids"] = rows[0]["frame_ids"][:4] + ["drama/nowhere/3"]
    _rewrite(corpus, rel, pa.Table.from_pylist(rows, schema=table.schema))
    frames_rel = "frames/drama/part-00000.parquet"
    frames = pq.read_table(corpus / frames_rel)
    _rewrite(corpus, frames_rel, frames.slice(1))
    code, out, _ = _run("verify", str(corpus))
    assert code == 1
    first = frames.column("frame_id")[0].as_py()
    assert out.splitlines()[1:] == [
        "  43 frames, manifest says 44",
        f"  2 frame ids of samples resolve to no frame (e.g. {first}, drama/nowhere/3)",
    ]


def test_verify_reports_unfinished_builds_and_empty_corpora(corpus: Path, tmp_path: Path) -> None:
    (corpus / "_work" / "lingoqa").mkdir(parents=True)
    code, out, _ = _run("verify", str(corpus))
    assert code == 0 and out.splitlines()[-1] == (
        "lingoqa: unfinished build (no manifest), not verified"
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    code, _, err = _run("verify", str(empty))
    assert (code, err) == (
        1,
        f"Error: {empty}: not a corpus (no manifests/, samples/, frames/ or _work/); expected "
        "the --out folder of `wisead-data build`\n",
    )
    (empty / "_work" / "drama").mkdir(parents=True)  # a build that never finished
    code, _, err = _run("verify", str(empty))
    assert (code, err) == (
        1,
        f"Error: {empty}: no finished build to verify (no manifests/*.json)\n",
    )
    code, _, err = _run("stats", str(tmp_path / "nope"))
    assert (code, err) == (
        1,
        f"Error: {tmp_path / 'nope'}: corpus folder not found; expected the "
        "--out folder of `wisead-data build`\n",
    )


def _edit_manifest(corpus: Path, edit) -> None:  # type: ignore[no-untyped-def]
    path = corpus / "manifests" / "drama.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))


def test_verify_finds_edited_reject_counts_and_config(corpus: Path) -> None:
    def more_rejects(m: dict) -> None:  # totals still add up: only the rejects file can tell
        m["counts"]["rejects"]["no_answer"] += 1
        m["counts"]["rejects_total"] += 1
        m["counts"]["input"] += 1
        m["config"]["jpeg_quality"] = 90

    _edit_manifest(corpus, more_rejects)
    (corpus / "rejects" / "drama-old.parquet").write_bytes(b"")
    code, out, _ = _run("verify", str(corpus))
    assert code == 1
    assert out.splitlines()[1:] == [
        "  config does not match config_hash (the manifest was edited)",
        "  rejects/drama-old.parquet: not listed in the manifest (a stray file)",
    ]
    (corpus / "rejects" / "drama-old.parquet").unlink()

    def config_back(m: dict) -> None:
        m["config"]["jpeg_quality"] = 95

    _edit_manifest(corpus, config_back)
    code, out, _ = _run("verify", str(corpus))
    assert code == 1
    assert out.splitlines()[1].startswith("  rejects by reason {'bad_record': 2, ")
    assert "differ from the manifest" in out and "'no_answer': 4" in out


def test_verify_survives_a_malformed_shard_entry(corpus: Path) -> None:
    def damage(m: dict) -> None:
        del m["shards"][0]["sha256"]
        m["shards"][1]["table"] = "bogus"

    _edit_manifest(corpus, damage)
    code, out, _ = _run("verify", str(corpus))
    assert code == 1
    lines = out.splitlines()[1:]
    assert "  manifest shards[0] lacks sha256; rebuild the source" in lines
    assert "  manifest shards[1] has table 'bogus'; rebuild the source" in lines


def test_query_on_a_damaged_corpus_is_one_line(corpus: Path) -> None:
    (corpus / "frames" / "drama" / "part-00000.parquet").unlink()
    code, _, err = _run("query", str(corpus), "SELECT count(*) FROM frames")
    assert code == 1
    assert err.startswith(f"Error: {corpus}: a corpus file cannot be read (")
    assert err.endswith(
        f"run `wisead-data verify {corpus}` to see which, then rebuild that source\n"
    )
    assert err.count("\n") == 1
