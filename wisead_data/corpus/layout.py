"""Reading a built corpus: its finished builds (sources with a manifest) and their files.

Only files listed by a manifest are part of a corpus: a part of an unfinished build, or a stray
file, is never read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..build.manifest import Manifest
from ..errors import CorpusError


def sql_list(paths: list[Path] | list[str]) -> str:
    """A DuckDB list literal of file paths, quotes escaped."""
    return "[" + ", ".join("'" + str(p).replace("'", "''") + "'" for p in paths) + "]"


@dataclass
class Corpus:
    root: Path

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        if not self.root.is_dir():
            raise CorpusError(
                f"{self.root}: corpus folder not found; expected the --out folder of "
                "`wisead-data build`"
            )
        if not any((self.root / d).is_dir() for d in ("manifests", "samples", "frames", "_work")):
            raise CorpusError(
                f"{self.root}: not a corpus (no manifests/, samples/, frames/ or _work/); "
                "expected the --out folder of `wisead-data build`"
            )

    def manifest_path(self, source: str) -> Path:
        return self.root / "manifests" / f"{source}.json"

    def sources(self) -> list[str]:
        """Sources with a finished build, sorted."""
        folder = self.root / "manifests"
        return sorted(p.stem for p in folder.glob("*.json")) if folder.is_dir() else []

    def manifest(self, source: str) -> Manifest:
        """The source's manifest, read once per Corpus object."""
        cache: dict[str, Manifest] = self.__dict__.setdefault("_manifests", {})
        if source not in cache:
            cache[source] = self._load(source)
        return cache[source]

    def _load(self, source: str) -> Manifest:
        path = self.manifest_path(source)
        if not path.is_file():
            raise CorpusError(
                f"{path}: no finished {source} build in this corpus; run `wisead-data build "
                f"{source} --raw DIR --out {self.root}` (or rerun it to resume)"
            )
        return Manifest.load(path)

    def manifests(self) -> dict[str, Manifest]:
        return {source: self.manifest(source) for source in self.sources()}

    def files(self, table: str, source: str | None = None) -> list[Path]:
        """The Parquet files of `table` listed by the manifests (of one source or all)."""
        sources = [source] if source else self.sources()
        return [
            self.root / shard["path"]
            for s in sources
            for shard in self.manifest(s).shards
            if shard["table"] == table
        ]

    def unfinished(self) -> list[str]:
        """Sources with build output but no manifest (an interrupted or running build)."""
        found = set()
        for table in ("samples", "frames", "_work"):
            folder = self.root / table
            if folder.is_dir():
                found |= {p.name for p in folder.iterdir() if p.is_dir()}
        return sorted(found - set(self.sources()))
