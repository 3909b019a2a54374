"""Parquet writing: temporary names renamed into place, sha256 and size taken while writing."""

from __future__ import annotations

import hashlib
import io
import os
import socket
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

ROW_GROUP_BYTES = 64 * 1024 * 1024  # frames: flush a row group at this many image bytes ...
ROW_GROUP_ROWS = 100  # ... or at this many rows (Hub viewer friendly)


@dataclass(frozen=True)
class ShardFile:
    """One written Parquet file, as listed in markers and in the manifest's `shards`."""

    path: str  # relative to the corpus root, posix
    table: str
    split: str | None
    rows: int
    bytes: int
    sha256: str

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class _HashingFile(io.RawIOBase):
    """A write-only file that hashes and counts every byte on its way to disk."""

    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.sha256 = hashlib.sha256()
        self.size = 0

    def writable(self) -> bool:
        return True

    def write(self, data: Any) -> int:
        view = memoryview(data)
        self.sha256.update(view)
        self.size += view.nbytes
        return self._file.write(view)

    def tell(self) -> int:
        return self.size

    def close(self) -> None:
        if not self.closed:
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()
        super().close()


_HOST = socket.gethostname().replace(".", "_") or "host"


def temp_path(final: Path) -> Path:
    """`.<name>.<host>.<pid>.tmp` beside `final`: unique per writer, so concurrent writers
    (slices of a build, on one or several hosts) never share a temporary file."""
    return final.with_name(f".{final.name}.{_HOST}.{os.getpid()}.tmp")


def stale_temp_files(folder: Path) -> list[Path]:
    """Temporary files under `folder` left by dead writers of this host (a killed build).
    Files of live writers, or of other hosts (whose processes cannot be seen), are kept."""
    stale = []
    for tmp in folder.rglob(".*.tmp") if folder.is_dir() else []:
        parts = tmp.name.rsplit(".", 3)  # [".<name>", host, pid, "tmp"]
        if len(parts) != 4 or parts[1] != _HOST or not parts[2].isdigit():
            continue
        if not _alive(int(parts[2])):
            stale.append(tmp)
    return stale


def _alive(pid: int) -> bool:
    """Whether process `pid` of this host still runs (a zombie, which a container's init may
    never reap, does not)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        with open(f"/proc/{pid}/stat", encoding="ascii", errors="replace") as fh:
            return fh.read().rsplit(")", 1)[-1].split()[0] != "Z"
    except (OSError, IndexError):
        return True


class ParquetSink:
    """Writes one Parquet file under a temporary name; `commit()` renames it into place."""

    def __init__(
        self, root: Path, relpath: str, schema: pa.Schema, table: str, split: str | None
    ) -> None:
        self.root, self.relpath, self.schema = root, relpath, schema
        self.table, self.split = table, split
        self.final = root / relpath
        self.final.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = temp_path(self.final)
        self._file = _HashingFile(self.tmp)
        self._writer = pq.ParquetWriter(self._file, schema, compression="zstd")
        self._pending: list[dict[str, Any]] = []
        self._pending_bytes = 0
        self.rows = 0

    def add(self, row: dict[str, Any], nbytes: int = 0) -> None:
        self._pending.append(row)
        self._pending_bytes += nbytes
        if len(self._pending) >= ROW_GROUP_ROWS or self._pending_bytes >= ROW_GROUP_BYTES:
            self.flush()

    @property
    def total_rows(self) -> int:
        return self.rows + len(self._pending)

    def add_table(self, table: pa.Table) -> None:
        self.flush()
        self._writer.write_table(table.cast(self.schema), row_group_size=ROW_GROUP_ROWS * 10)
        self.rows += table.num_rows

    def flush(self) -> None:
        if self._pending:
            batch = pa.Table.from_pylist(self._pending, schema=self.schema)
            self._writer.write_table(batch)
            self.rows += batch.num_rows
            self._pending, self._pending_bytes = [], 0

    def commit(self) -> ShardFile:
        self.flush()
        self._writer.close()
        self._file.close()
        os.replace(self.tmp, self.final)
        return ShardFile(
            self.relpath,
            self.table,
            self.split,
            self.rows,
            self._file.size,
            self._file.sha256.hexdigest(),
        )

    def abort(self) -> None:
        try:
            self._writer.close()
            self._file.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def write_table(
    root: Path, relpath: str, table: pa.Table, name: str, split: str | None = None
) -> ShardFile:
    sink = ParquetSink(root, relpath, table.schema, name, split)
    try:
        sink.add_table(table)
        return sink.commit()
    except BaseException:
        sink.abort()
        raise


def write_json_atomic(path: Path, text: str) -> None:
    """Write `text` to `path` so that a reader sees the old file or the whole new one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def file_sha256(path: Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def marker_path(out: Path, source: str, shard_name: str) -> Path:
    """Where a shard task's completion marker lives (its own folder, written last)."""
    return out / "_work" / source / "markers" / f"{shard_name}.json"
