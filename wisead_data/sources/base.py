"""The Source protocol and what a scanner yields: one `ClipScan` per clip.

A source's scanner reads annotations only (no pixels, no stat of frame files) and yields, per
clip, a `ClipTask` (the frames it needs and the samples that use them) plus the `Reject`s and
skip counts of the candidate samples it could not build. Pixel work, and the rejects that only
reading pixels can reveal (a missing or corrupt file), happen in `build/execute.py`.

Unit of accounting: a *candidate sample* is one input record times one task the source builds
from it. Every candidate of a clip is exactly one of: a `SampleSpec` in `task.samples`, a
`Reject` in `rejects`, or one count in `skipped`.
"""

from __future__ import annotations

import dataclasses
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import Any, ClassVar, Literal


@dataclass(frozen=True, slots=True)
class FrameFile:
    """One frame stored as an image file under the raw root."""

    index: int  # frame number in the source sequence (part of the frame id)
    path: str  # posix path relative to the raw root
    time_s: float | None = None  # seconds from clip start, when known
    # (x0, y0, x1, y1) as fractions of the image's width/height, e.g. (0, 0, 1, 0.25) = the top
    # quarter; cutting re-encodes the frame once. None = the file's bytes are passed through.
    crop: tuple[float, float, float, float] | None = None


@dataclass(frozen=True, slots=True)
class VideoFile:
    """A clip stored as one animated GIF or video file under the raw root."""

    path: str  # posix path relative to the raw root
    kind: Literal["gif", "video"]


@dataclass(slots=True)
class SampleSpec:
    """One sample row, minus what only the pixels can tell (frame ids of video clips)."""

    id: str
    task: str
    split: str
    question: str
    answer: str
    references: list[str]
    template: str  # "<template id>@<version>"
    meta: dict[str, Any]
    record: int  # position of the input record it came from (for reject rows)
    input: str | None = None  # annotation file (relative to raw root) the record came from
    frames: tuple[int, ...] | None = None  # file clips: the 5 FrameFile.index values, in order
    window: tuple[float, float] | None = None  # video clips: [t0, t1] s; None = whole clip
    target_point: list[float] | None = None
    waypoints: list[list[float]] | None = None


@dataclass(slots=True)
class Reject:
    """A candidate sample that was not built, with a reason code and a human detail."""

    reason: str
    detail: str
    record: int | None
    task: str | None
    split: str | None = None
    clip_id: str | None = None
    sample_id: str | None = None
    input: str | None = None


@dataclass(slots=True)
class ClipTask:
    """The frames one clip needs and the samples that use them. Exactly one of files/video."""

    clip_id: str
    samples: list[SampleSpec]
    files: list[FrameFile] = field(default_factory=list)
    video: VideoFile | None = None
    est_bytes: int = 0  # estimated output bytes (frames + rows), used to cut shards


@dataclass(slots=True)
class ClipScan:
    """Everything a scanner says about one clip."""

    clip_id: str
    task: ClipTask | None
    rejects: list[Reject] = field(default_factory=list)
    skipped: Counter[str] = field(default_factory=Counter)
    records: int = 0  # raw input records that belong to this clip
    notes: list[str] = field(default_factory=list)  # what a user should know about this clip

    @property
    def candidates(self) -> int:
        built = len(self.task.samples) if self.task else 0
        return built + len(self.rejects) + sum(self.skipped.values())


@dataclass(frozen=True, kw_only=True)
class SourceOptions:
    """Source-specific options; each source subclasses this with its own fields."""

    def to_dict(self) -> dict[str, Any]:
        return {f.name: _jsonable(getattr(self, f.name)) for f in dataclasses.fields(self)}


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list | frozenset | set):
        items = sorted(value) if isinstance(value, frozenset | set) else value
        return [_jsonable(v) for v in items]
    return value


class Source:
    """Base of every source: a name, its tasks, its expected raw layout, and `scan`."""

    name: ClassVar[str]
    tasks: ClassVar[tuple[str, ...]]
    splits: ClassVar[tuple[str, ...]]
    layout: ClassVar[str]  # the expected raw layout, shown by `wisead-data sources`
    Options: ClassVar[type[SourceOptions]] = SourceOptions

    def scan(self, raw: Path, options: SourceOptions) -> Iterator[ClipScan]:
        """Yield one ClipScan per clip (any order; the planner sorts by clip id)."""
        raise NotImplementedError

    def scan_units(self, raw: Path, options: SourceOptions) -> list[Any] | None:
        """Independent pieces of the scan (e.g. CARLA routes) that `scan_unit` reads one at a
        time, so the pipeline can scan them in parallel; None (the default) scans in one go.
        Units must be picklable; a source that has them makes `scan` their concatenation."""
        return None

    def scan_unit(self, raw: Path, options: SourceOptions, unit: Any) -> list[ClipScan]:
        """The ClipScans of one unit of `scan_units`."""
        raise NotImplementedError

    def notes(self) -> list[str]:
        """What a user should know about the last scan (e.g. an absent subset). The pipeline
        records them in the manifest and the CLI prints them."""
        return []


def resolve_inside(raw: Path, relative: str) -> str | None:
    """`relative` normalised to a posix path inside `raw`, or None when it escapes the root.

    Pure path arithmetic (no file system access): absolute paths and `..` that climb above the
    root escape; `a/../b` inside the root is fine.
    """
    path = PurePosixPath(relative.replace("\\", "/"))
    if path.is_absolute() or (relative[1:3] == ":/"):
        return None
    parts: list[str] = []
    for part in path.parts:
        if part in ("", "."):
            continue
        if part == "..":
            if not parts:
                return None
            parts.pop()
        else:
            parts.append(part)
    if not parts:
        return None
    return "/".join(parts)
