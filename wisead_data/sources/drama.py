"""DRAMA (Honda Research Institute, WACV 2023): risk and suggestion QA on 2 s clips.

Reads `integrated_output_v2.json` (a list of records) and, per record, the clip's `movie.gif`
under `combined/`. Two candidate samples per record: `risk` (answer `Caption`) and
`suggestion` (answer `Suggestions (to the ego car)`), each with 5 uniform GIF frames.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from ..errors import AnnotationError, RawLayoutError
from ..templates import template
from .base import (
    ClipScan,
    ClipTask,
    Reject,
    SampleSpec,
    Source,
    SourceOptions,
    VideoFile,
    resolve_inside,
)

ANNOTATIONS = "integrated_output_v2.json"
URL_MARKER = "/data/drama/"
REQUIRED = ("s3_fileUrl", "s3_instructionReference", "Caption", "Suggestions (to the ego car)")
TASK_FIELDS = {"risk": "Caption", "suggestion": "Suggestions (to the ego car)"}
EST_BYTES_PER_CLIP = 5 * 120_000 + 2 * 600  # 5 half-resolution q95 JPEGs + 2 sample rows


@dataclass(frozen=True, kw_only=True)
class DramaOptions(SourceOptions):
    drop_no_risk: bool = False  # skip records with Risk == "No" (public converters do)
    cut_suggestion: bool = False  # cut suggestions at the first "(" (public converters do)


class _BadRecord(Exception):
    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason, self.detail = reason, detail


def url_to_path(url: Any, key: str) -> str:
    """The release path `combined/...` of an S3 URL (or of an already relative path)."""
    if not isinstance(url, str) or not url.strip():
        raise _BadRecord("bad_record", f"{key} is not a non-empty string: {url!r}")
    url = url.strip()
    if URL_MARKER in url:
        rel = url.split(URL_MARKER, 1)[1]
    elif "/combined/" in url:  # another bucket or mirror: the release path starts at combined/
        rel = "combined/" + url.split("/combined/", 1)[1]
    elif "://" in url:
        raise _BadRecord("bad_record", f"{key} {url!r} has no {URL_MARKER!r} part")
    else:
        rel = url
    return rel


def parse_geometry(value: Any) -> tuple[list[list[int]] | None, str | None]:
    """(box corners as ints via `int(float(v))`, None), or (None, why) when unparsable.

    `[]` or a missing key means no box. Neither task needs the box, so a malformed one is
    recorded in `meta` (`geometry_error`) and never costs the record its samples.
    """
    if value is None or value == []:
        return None, None
    try:
        return [[int(float(x)), int(float(y))] for x, y in value], None
    except (TypeError, ValueError):
        return None, f"not a list of [x, y] numbers: {value!r}"[:200]


def clip_paths(raw: Path, record: dict[str, Any]) -> tuple[str, str, str]:
    """(clip id, gif path, key-frame path) of a record, all relative to the raw root."""
    key_rel = url_to_path(record["s3_fileUrl"], "s3_fileUrl")
    reference = record["s3_instructionReference"]
    has_reference = isinstance(reference, str) and reference.strip() != ""
    clip_rel = url_to_path(reference, "s3_instructionReference") if has_reference else ""
    key_path = resolve_inside(raw, key_rel)
    if key_path is None:
        raise _BadRecord("path_escape", f"s3_fileUrl {key_rel!r} resolves outside the raw root")
    if clip_rel.lower().endswith(".gif"):
        gif_path = resolve_inside(raw, clip_rel)
        if gif_path is None:
            raise _BadRecord(
                "path_escape", f"s3_instructionReference {clip_rel!r} resolves outside the raw root"
            )
    else:  # no or a non-GIF clip reference: the clip is the movie.gif beside the key frame
        gif_path = str(PurePosixPath(key_path).parent / "movie.gif")
    folder = PurePosixPath(gif_path).parent
    parts = folder.parts
    clip_id = (
        "/".join(parts[1:]) if parts and parts[0] == "combined" and len(parts) > 1 else str(folder)
    )
    return clip_id, gif_path, key_path


def load_records(raw: Path) -> list[Any]:
    path = raw / ANNOTATIONS
    if not path.is_file():
        raise RawLayoutError(
            f"{path}: DRAMA annotations not found; expected {ANNOTATIONS} at the raw root "
            "(beside combined/); point --raw at the folder that holds it"
        )
    try:
        records = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise AnnotationError(
            f"{path}: unreadable JSON ({exc}); expected the release's list of records"
        ) from None
    if not isinstance(records, list):
        raise AnnotationError(
            f"{path}: expected a JSON list of records, found {type(records).__name__}"
        )
    return records


class DramaSource(Source):
    name = "drama"
    tasks = ("risk", "suggestion")
    splits = ("train",)
    Options = DramaOptions
    layout = (
        "DRAMA: integrated_output_v2.json + combined/<YYYY-MMDD-HHMMSS>/<frameid>/movie.gif "
        "and combined/titan/clip_<n>_<frameid>/movie.gif\n"
        "  <raw>/integrated_output_v2.json      list of records (s3_fileUrl, "
        "s3_instructionReference, Risk, Caption, Suggestions (to the ego car), ...)\n"
        "  <raw>/combined/<session>/<frame>/{frame_<frame>.png, movie.gif}\n"
        "  <raw>/combined/titan/clip_<n>_<frame>/{frame_<frame>.png, movie.gif}"
    )

    def scan(self, raw: Path, options: SourceOptions) -> Iterator[ClipScan]:
        assert isinstance(options, DramaOptions)
        templates = {task: template("drama", task) for task in self.tasks}
        clips: dict[str, ClipScan] = {}
        ids: Counter[str] = Counter()
        for pos, record in enumerate(load_records(raw)):
            self._scan_record(raw, pos, record, options, templates, clips, ids)
        yield from clips.values()

    def _scan_record(
        self,
        raw: Path,
        pos: int,
        record: Any,
        options: DramaOptions,
        templates: dict[str, Any],
        clips: dict[str, ClipScan],
        ids: Counter[str],
    ) -> None:
        try:
            if not isinstance(record, dict):
                kind = type(record).__name__
                raise _BadRecord("bad_record", f"record is a {kind}, not an object")
            missing = [k for k in REQUIRED if k not in record]
            if missing:
                raise _BadRecord("bad_record", f"missing keys: {', '.join(missing)}")
            clip_id, gif_path, key_path = clip_paths(raw, record)
            geometry, geometry_error = parse_geometry(record.get("geometry"))
        except _BadRecord as bad:
            orphan = ClipScan(f"~record-{pos:06d}", None, records=1)
            for task in self.tasks:
                orphan.rejects.append(
                    Reject(bad.reason, bad.detail, pos, task, "train", None, None, ANNOTATIONS)
                )
            clips[orphan.clip_id] = orphan
            return
        scan = clips.get(clip_id)
        if scan is None:
            scan = clips[clip_id] = ClipScan(
                clip_id, ClipTask(clip_id, [], video=VideoFile(gif_path, "gif"))
            )
        assert scan.task is not None
        scan.records += 1
        meta = {
            "record": pos,
            "Risk": record.get("Risk"),
            "Intention of Ego-vehicle": record.get("Intention of Ego-vehicle"),
            "geometry": geometry,
            **({"geometry_error": geometry_error} if geometry_error else {}),
            "key_frame": key_path,
            "clip": gif_path,
        }
        for task, field in TASK_FIELDS.items():
            base_id = f"drama/{clip_id}/{task}"
            ids[base_id] += 1
            sample_id = base_id if ids[base_id] == 1 else f"{base_id}-{ids[base_id]}"
            if options.drop_no_risk and str(record.get("Risk", "")).strip().lower() == "no":
                scan.skipped["no_risk"] += 1
                continue
            answer = record[field]
            answer = answer.strip() if isinstance(answer, str) else ""
            if task == "suggestion" and options.cut_suggestion and "(" in answer:
                answer = answer.split("(", 1)[0].strip()
            if not answer or answer.upper() == "N/A":
                detail = f"{field} is {record[field]!r}"
                scan.rejects.append(
                    Reject("no_answer", detail, pos, task, "train", clip_id, sample_id, ANNOTATIONS)
                )
                continue
            scan.task.samples.append(
                SampleSpec(
                    id=sample_id,
                    task=task,
                    split="train",
                    question=templates[task].question,
                    answer=answer,
                    references=[answer],
                    template=templates[task].ref,
                    meta=meta,
                    record=pos,
                    input=ANNOTATIONS,
                )
            )
        scan.task.est_bytes = EST_BYTES_PER_CLIP
