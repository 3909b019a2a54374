"""Shared fixtures: synthetic raw releases generated once per session, and corpus readers."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq
import pytest


def read_table(corpus: Path, table: str, source: str) -> pa.Table:
    """Every Parquet part of `table` (samples, frames or rejects) of `source`, concatenated."""
    if table == "rejects":
        return pq.read_table(corpus / "rejects" / f"{source}.parquet")
    parts = sorted((corpus / table / source).rglob("part-*.parquet"))
    return pa.concat_tables([pq.read_table(p) for p in parts])


def rows(corpus: Path, table: str, source: str) -> list[dict[str, Any]]:
    return read_table(corpus, table, source).to_pylist()


def manifest(corpus: Path, source: str) -> dict[str, Any]:
    return json.loads((corpus / "manifests" / f"{source}.json").read_text())


@pytest.fixture(scope="session")
def drama_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from wisead_data.synthetic.drama import make_release

    root = tmp_path_factory.mktemp("drama") / "raw"
    make_release(root, seed=0)
    return root


@pytest.fixture(scope="session")
def lingoqa_raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from wisead_data.synthetic.lingoqa import make_release

    root = tmp_path_factory.mktemp("lingoqa") / "raw"
    make_release(root, seed=0)
    return root


@pytest.fixture(scope="session")
def drama_corpus(drama_raw: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from wisead_data.build.pipeline import build

    out = tmp_path_factory.mktemp("drama-corpus")
    build("drama", drama_raw, out, workers=1)
    return out
