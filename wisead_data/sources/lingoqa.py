"""LingoQA (`wayveai/LingoQA`): native VQA over 5-frame segments, train and evaluation.

Raw release (SOURCES.md §2.1): three subset folders, each its own root, each holding one
parquet file and the segments' JPEGs. `images` entries are relative to the subset folder.

- subset `action` -> task `action`, split `train`, `action/train.parquet`
- subset `scenery` -> task `scenery`, split `train`, `scenery/train.parquet`
- subset `evaluation` -> task `eval`, split `val`, `evaluation/val.parquet`

A clip is one segment of one subset: clip id `<subset>/<segment_id>`, frames `images[0..4]`
(1 Hz, third-party), copied byte for byte by the pipeline. Sample id
`lingoqa/<subset>/<question_id>`.

Accounting. Train: one candidate per parquet row (a repeated question id gets `-2`, `-3`, ...
in file order). Eval: one candidate per `question_id` group (its rows are its references, in
file order, empty ones dropped); a row that disagrees with the first row of its group
(segment_id, question or images) is split off as a candidate of its own and rejected
(`bad_record`), as is a row with no usable question_id or segment_id. `ClipScan.records` counts
the parquet rows of the segment.

Rejects made here: `bad_record`, `path_escape` (an `images` entry resolving outside its
subset folder), `no_question`, `no_answer`. `missing_frame` is found by the executor.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import AnnotationError, RawLayoutError, UsageError
from ..templates import template
from .base import (
    ClipScan,
    ClipTask,
    FrameFile,
    Reject,
    SampleSpec,
    Source,
    SourceOptions,
    resolve_inside,
)

FRAMES = 5
COLUMNS = ("question_id", "segment_id", "images", "question", "answer")
FRAME_BYTES, ROW_BYTES = 120_000, 500
NO_SEGMENT = "_no_segment_id"  # clip key (under the subset) of rows without a usable segment_id
# (normalised frame paths, None) or (None, (reason, detail)) for one row's `images` value
_Paths = tuple[tuple[str, ...] | None, tuple[str, str] | None]


@dataclass(frozen=True)
class Subset:
    name: str  # folder under the raw root
    task: str
    split: str
    input: str  # parquet path relative to the raw root
    grouped: bool  # one sample per question_id (rows = references)


SUBSETS: dict[str, Subset] = {
    "action": Subset("action", "action", "train", "action/train.parquet", False),
    "scenery": Subset("scenery", "scenery", "train", "scenery/train.parquet", False),
    "evaluation": Subset("evaluation", "eval", "val", "evaluation/val.parquet", True),
}

LAYOUT = """\
LingoQA/                      (--raw points here; each subset folder is its own root)
  action/train.parquet        columns question_id, segment_id, images, question, answer
  action/images/train/<segment_id>/0.jpg .. 4.jpg
  scenery/train.parquet
  scenery/images/train/<segment_id>/0.jpg .. 4.jpg
  evaluation/val.parquet      one row per reference answer (2 per question_id)
  evaluation/images/val/<segment_id>/0.jpg .. 4.jpg
images entries are relative to their subset folder; absent subsets are skipped (not all)."""


@dataclass(frozen=True, kw_only=True)
class LingoQAOptions(SourceOptions):
    """Which subset folders to build (default: all three)."""

    subsets: tuple[str, ...] = ("action", "scenery", "evaluation")


@dataclass(slots=True)
class _Row:
    record: int
    question_id: str | None  # None: null, empty or not a string/int
    segment_id: str | None  # None: null, empty, not a string or contains a slash
    images: tuple[str, ...] | None  # normalised raw-root paths, when usable
    image_problem: tuple[str, str] | None  # (reason, detail) when not usable
    question: str | None  # trimmed; "" when null/blank; None when not a string
    answer: str | None
    sample_id: str | None = None

    def field_problem(self) -> str | None:
        for name in ("question_id", "segment_id", "question", "answer"):
            if getattr(self, name) is None:
                return f"{name} is null, empty or not a string"
        return None


@dataclass(slots=True)
class _Segment:
    rows: list[_Row] = field(default_factory=list)
    rejects: list[Reject] = field(default_factory=list)
    samples: list[SampleSpec] = field(default_factory=list)
    canonical: tuple[str, ...] | None = None


class LingoQASource(Source):
    name = "lingoqa"
    tasks = ("action", "scenery", "eval")
    splits = ("train", "val")
    layout = LAYOUT
    Options = LingoQAOptions

    def __init__(self) -> None:
        # Set by `scan` (and `present_subsets`): the requested subsets whose parquet is absent.
        self.missing_subsets: tuple[str, ...] = ()

    def present_subsets(self, raw: Path, options: SourceOptions) -> list[Subset]:
        """The requested subsets whose parquet exists; RawLayoutError when there is none."""
        wanted = tuple(dict.fromkeys(getattr(options, "subsets", LingoQAOptions().subsets)))
        unknown = [s for s in wanted if s not in SUBSETS]
        if unknown or not wanted:
            raise UsageError(
                f"--subsets {', '.join(map(str, wanted)) or '(none)'}: "
                f"{'unknown ' + ', '.join(map(str, unknown)) if unknown else 'none given'}; "
                f"expected one or more of {', '.join(SUBSETS)}"
            )
        raw = Path(raw)
        present = [SUBSETS[s] for s in wanted if (raw / SUBSETS[s].input).is_file()]
        self.missing_subsets = tuple(s for s in wanted if not (raw / SUBSETS[s].input).is_file())
        if not present:
            expected = ", ".join(SUBSETS[s].input for s in wanted)
            raise RawLayoutError(
                f"{raw}: no LingoQA parquet found; expected {expected} under the raw root"
                f"{_layout_hint(raw)}"
            )
        return present

    def notes(self) -> list[str]:
        return [f"{SUBSETS[s].input} absent: subset {s} not built" for s in self.missing_subsets]

    def scan(self, raw: Path, options: SourceOptions) -> Iterator[ClipScan]:
        """Check every present parquet's columns now, then yield clips subset by subset."""
        raw = Path(raw)
        subsets = self.present_subsets(raw, options)
        for subset in subsets:
            _check_columns(raw, subset)
        return self._scan(raw, subsets)

    def _scan(self, raw: Path, subsets: list[Subset]) -> Iterator[ClipScan]:
        for subset in subsets:
            yield from scan_subset(raw, subset)


def _layout_hint(raw: Path) -> str:
    if (raw / "LingoQA").is_dir():
        return f"; found a LingoQA/ folder inside: pass --raw {raw / 'LingoQA'}"
    if (raw / "train.parquet").is_file() or (raw / "val.parquet").is_file():
        return (
            f"; {raw} looks like one subset folder: pass its parent (the folder holding "
            "action/, scenery/ and evaluation/)"
        )
    if not raw.is_dir():
        return f"; {raw} is not a folder"
    return "; download the action, scenery and evaluation folders and unzip their images.zip"


def _check_columns(raw: Path, subset: Subset) -> None:
    import pyarrow.parquet as pq

    path = raw / subset.input
    try:
        names = pq.ParquetFile(path).schema_arrow.names
    except Exception as exc:  # corrupt or not a parquet file
        raise AnnotationError(
            f"{path}: cannot read as parquet ({exc}); expected the LingoQA {subset.name} "
            "parquet file: download it again"
        ) from exc
    missing = [c for c in COLUMNS if c not in names]
    if missing:
        raise AnnotationError(
            f"{path}: missing required column(s) {', '.join(missing)}; expected "
            f"{', '.join(COLUMNS)}; found {', '.join(names) or 'none'}. Is this the LingoQA "
            f"{subset.name} parquet?"
        )


def _read_rows(raw: Path, subset: Subset) -> Iterator[_Row]:
    """The parquet's rows in file order, reading only the required columns in batches."""
    import pyarrow.parquet as pq

    record = 0
    cache: dict[tuple[Any, ...], _Paths] = {}  # the rows of a segment share their images
    batches = pq.ParquetFile(raw / subset.input).iter_batches(columns=list(COLUMNS))
    while True:
        try:
            batch = next(batches, None)
        except (OSError, ValueError) as exc:  # pyarrow: a corrupt page or row group
            raise AnnotationError(
                f"{raw / subset.input}: unreadable after row {record} "
                f"({' '.join(str(exc).split())}); expected the "
                f"LingoQA {subset.name} parquet file: download it again"
            ) from None
        if batch is None:
            break
        cols = {c: batch.column(c).to_pylist() for c in COLUMNS}
        for i in range(batch.num_rows):
            images, problem = _cached_frame_paths(raw, subset, cols["images"][i], cache)
            yield _Row(
                record=record,
                question_id=_ident(cols["question_id"][i]),
                segment_id=_ident(cols["segment_id"][i], segment=True),
                images=images,
                image_problem=problem,
                question=_text(cols["question"][i]),
                answer=_text(cols["answer"][i]),
            )
            record += 1


def _cached_frame_paths(
    raw: Path, subset: Subset, images: Any, cache: dict[tuple[Any, ...], _Paths]
) -> _Paths:
    try:
        key = tuple(images) if isinstance(images, list) else None
        hash(key)
    except TypeError:
        key = None
    if key is None:
        return _frame_paths(raw, subset, images)
    if key not in cache:
        if len(cache) >= 4096:
            cache.clear()
        cache[key] = _frame_paths(raw, subset, images)
    return cache[key]


def _ident(value: Any, segment: bool = False) -> str | None:
    if isinstance(value, bool) or not isinstance(value, str | int):
        return None
    text = str(value).strip()
    if not text or (segment and ("/" in text or "\\" in text or text in (".", ".."))):
        return None
    return text


def _text(value: Any) -> str | None:
    if value is None:
        return ""
    return value.strip() if isinstance(value, str) else None


def _frame_paths(raw: Path, subset: Subset, images: Any) -> _Paths:
    """(normalised paths, None) or (None, (reason, detail)) for one row's `images` value."""
    if (
        not isinstance(images, list | tuple)
        or len(images) != FRAMES
        or not all(isinstance(p, str) and p.strip() for p in images)
    ):
        found = f"{len(images)} entries" if isinstance(images, list | tuple) else repr(images)
        return None, (
            "bad_record",
            f"images must be a list of {FRAMES} non-empty path strings; found {found}",
        )
    out = []
    for k, entry in enumerate(images):
        inner = resolve_inside(raw, entry)  # the subset folder is the root of its entries
        if inner is None:
            return None, (
                "path_escape",
                f"images[{k}] = {entry!r} resolves outside the {subset.name}/ folder (its own "
                f"root); expected a relative path such as images/{subset.split}/<segment_id>/"
                f"{k}.jpg",
            )
        out.append(f"{subset.name}/{inner}")
    return tuple(out), None


def scan_subset(raw: Path, subset: Subset) -> Iterator[ClipScan]:
    """One ClipScan per segment of one subset (sorted by segment id)."""
    segments: dict[str, _Segment] = {}
    ids: Counter[str] = Counter()
    for row in _read_rows(raw, subset):
        if row.question_id is not None:
            ids[row.question_id] += 1
            n = ids[row.question_id]
            base = f"lingoqa/{subset.name}/{row.question_id}"
            row.sample_id = base if (subset.grouped or n == 1) else f"{base}-{n}"
        segments.setdefault(row.segment_id or NO_SEGMENT, _Segment()).rows.append(row)

    for seg in segments.values():  # the images most rows of the segment agree on
        votes = Counter(r.images for r in seg.rows if r.images is not None)
        if votes:
            seg.canonical = max(votes, key=lambda k: votes[k])  # ties: first seen

    ref = template("lingoqa", subset.task).ref
    if subset.grouped:
        _judge_groups(subset, segments, ref)
    else:
        for key, seg in segments.items():
            for row in seg.rows:
                _judge(subset, key, seg, row, [row.answer or ""], ref, {})

    for key in sorted(segments):
        seg = segments[key]
        clip_id = f"{subset.name}/{key}"
        task = None
        if seg.samples and seg.canonical is not None:
            files = [
                FrameFile(index=k, path=p, time_s=float(k)) for k, p in enumerate(seg.canonical)
            ]
            est = FRAMES * FRAME_BYTES + ROW_BYTES * len(seg.samples)
            task = ClipTask(clip_id=clip_id, samples=seg.samples, files=files, est_bytes=est)
        yield ClipScan(clip_id=clip_id, task=task, rejects=seg.rejects, records=len(seg.rows))


def _reject(
    subset: Subset, key: str, row: _Row, reason: str, detail: str, sid: str | None
) -> Reject:
    return Reject(
        reason=reason,
        detail=detail,
        record=row.record,
        task=subset.task,
        split=subset.split,
        clip_id=None if key == NO_SEGMENT else f"{subset.name}/{key}",
        sample_id=sid,
        input=subset.input,
    )


def _judge(
    subset: Subset,
    key: str,
    seg: _Segment,
    row: _Row,
    answers: list[str],
    ref: str,
    extra_meta: dict[str, Any],
) -> None:
    """Turn one candidate (a train row, or an eval group led by `row`) into a sample or reject."""

    def reject(reason: str, detail: str) -> None:
        seg.rejects.append(_reject(subset, key, row, reason, detail, row.sample_id))

    problem = row.field_problem()
    if problem:
        return reject("bad_record", problem)
    if row.image_problem:
        return reject(*row.image_problem)
    if row.images != seg.canonical:
        return reject(
            "bad_record",
            f"images {list(row.images or ())} differ from the {list(seg.canonical or ())} "
            f"that most rows of segment {key} list",
        )
    if not row.question:
        return reject("no_question", "question is empty after trimming whitespace")
    references = [a for a in answers if a]
    if not references:
        return reject("no_answer", "answer is empty after trimming whitespace")
    assert row.sample_id is not None and row.question_id is not None
    meta = {"question_id": row.question_id, "segment_id": key, "subset": subset.name}
    seg.samples.append(
        SampleSpec(
            id=row.sample_id,
            task=subset.task,
            split=subset.split,
            question=row.question,
            answer=references[0],
            references=references,
            template=ref,
            meta={**meta, **extra_meta},
            record=row.record,
            input=subset.input,
            frames=tuple(range(FRAMES)),
        )
    )


def _judge_groups(subset: Subset, segments: dict[str, _Segment], ref: str) -> None:
    """Eval: one candidate per question_id; rows that do not fit their group stand alone."""
    groups: dict[str, list[_Row]] = {}
    rows_in_file_order = sorted(
        ((key, row) for key, seg in segments.items() for row in seg.rows),
        key=lambda item: item[1].record,
    )
    for key, row in rows_in_file_order:
        problem = row.field_problem()
        if problem or row.question_id is None:
            segments[key].rejects.append(
                _reject(subset, key, row, "bad_record", str(problem), None)
            )
            continue
        groups.setdefault(row.question_id, []).append(row)
    for qid, rows in groups.items():
        first = rows[0]
        members = [first]
        for row in rows[1:]:
            differs = [
                name
                for name in ("segment_id", "question", "images")
                if getattr(row, name) != getattr(first, name)
            ]
            if differs:
                key = row.segment_id or NO_SEGMENT
                detail = (
                    f"{', '.join(differs)} of this row differ from the first row "
                    f"(record {first.record}) of question_id {qid}; split off as its own record"
                )
                segments[key].rejects.append(_reject(subset, key, row, "bad_record", detail, None))
            else:
                members.append(row)
        key = first.segment_id or NO_SEGMENT
        answers = [r.answer or "" for r in members]
        extra = {"rows": len(members), "empty_answers": sum(1 for a in answers if not a)}
        _judge(subset, key, segments[key], first, answers, ref, extra)
