"""DuckDB over a corpus: views `samples`, `frames`, `rejects`, `shards`, `manifests`.

The views read exactly the files the manifests list (finished builds only). A source's
samples gain no columns; `frames.image` holds the JPEG bytes, so select the columns you need.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

from ..schemas import MANIFESTS_VIEW, SHARDS_VIEW, TABLES
from .layout import Corpus, sql_list

if TYPE_CHECKING:
    import duckdb


def connect(corpus: Corpus) -> duckdb.DuckDBPyConnection:
    import duckdb
    import pyarrow as pa

    con = duckdb.connect()
    for table, schema in TABLES.items():
        files = corpus.files(table)
        if files:
            con.execute(
                f"CREATE VIEW {table} AS SELECT * FROM read_parquet({sql_list(files)}, "
                "hive_partitioning = false)"
            )
        else:
            con.register(f"_{table}_empty", schema.empty_table())
            con.execute(f"CREATE VIEW {table} AS SELECT * FROM _{table}_empty")
    shards, manifests = [], []
    for source, m in corpus.manifests().items():
        shards += [dict(s, source=source) for s in m.shards]
        c = m.counts
        manifests.append(
            {
                "source": source,
                "created_at": m.created_at,
                "config_hash": m.config_hash,
                "wisead_data_version": m.wisead_data_version,
                "records": c.records,
                "input": c.input,
                "samples": c.samples_total,
                "frames": c.frames,
                "rejects": c.rejects_total,
                "skipped": c.skipped_total,
                "config": json.dumps(m.config, sort_keys=True),
            }
        )
    con.register("_shards", pa.Table.from_pylist(shards, schema=SHARDS_VIEW))
    con.execute("CREATE VIEW shards AS SELECT * FROM _shards")
    con.register("_manifests", pa.Table.from_pylist(manifests, schema=MANIFESTS_VIEW))
    con.execute("CREATE VIEW manifests AS SELECT * FROM _manifests")
    return con


def run_query(corpus: Corpus, sql: str) -> tuple[list[str], list[tuple[Any, ...]]]:
    """(column names, rows) of `sql` over the corpus views."""
    import duckdb

    from ..errors import CorpusError, UsageError

    try:
        con = connect(corpus)
    except duckdb.Error as exc:  # a listed file missing or damaged
        first = str(exc).strip().splitlines()[0]
        raise CorpusError(
            f"{corpus.root}: a corpus file cannot be read ({first}); run `wisead-data verify "
            f"{corpus.root}` to see which, then rebuild that source"
        ) from None
    try:
        rel = con.sql(sql)
        if rel is None:
            return [], []
        return list(rel.columns), rel.fetchall()
    except duckdb.Error as exc:
        first = str(exc).strip().splitlines()[0]
        raise UsageError(
            f"query failed: {first}; the views are samples, frames, rejects, shards, manifests"
        ) from None
    finally:
        con.close()
