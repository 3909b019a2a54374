"""A small synthetic LingoQA release in the real layout (SOURCES.md §2.1), for tests and demo.

    action/train.parquet      scenery/train.parquet      evaluation/val.parquet
    <subset>/images/{train,val}/<segment_id>/0.jpg .. 4.jpg   (64 x 48)

Segment `s` (0..8, action 0-2, scenery 3-5, evaluation 6-8) frame `k` encodes the number
`10 * s + k` (`pixels.encode_frame`), so a test can tell which files were copied. Ids are
32-hex, drawn from `seed`; everything else is fixed. The evaluation parquet has exactly two
rows (references) per question_id, one question's rows not adjacent, and the
`__index_level_0__` column pandas writes for a filtered frame.

Dirty cases (expected outcome):
- action segment 1: frame file 3.jpg is missing -> its 2 samples `missing_frame` (at build)
- action segment 2: a row whose images[2] is `../../secret/2.jpg` -> `path_escape`;
  a row with an empty answer -> `no_answer`
- scenery segment 0: a question_id used twice -> samples `<id>` and `<id>-2`
- scenery segment 1: a whitespace-only question -> `no_question`
- scenery segment 2: a row with 4 images -> `bad_record`
- evaluation segment 7: a question with one empty reference (kept: the other one);
  evaluation segment 8: a question whose two references are both blank -> `no_answer`
- answers with surrounding whitespace (trimmed on build)
"""

from __future__ import annotations

import io
import random
from pathlib import Path
from typing import Any

from .pixels import encode_frame

WIDTH, HEIGHT = 64, 48
JUSTIFY = (
    'What is the current action and its justification? Answer in the form "action, justification".'
)
LIGHT = "Is there a traffic light? If yes, what color is displayed?"
PEDESTRIANS = "How many pedestrians can be seen?"

# (segment, question, answer) per row, in file order; segment is the index within the subset.
ACTION = [
    (0, JUSTIFY, "  Slowing down, because a pedestrian is crossing ahead.  "),
    (0, "Why is the ego vehicle keeping its lane?", "Because the road ahead is clear."),
    (1, JUSTIFY, "Accelerating, because the traffic light turned green."),
    (1, "What is the ego vehicle doing?", "It is turning left at the junction."),
    (2, JUSTIFY, "Stopping, because the car in front is braking."),
    (2, "Is the ego vehicle overtaking?", "No, it is following the lead vehicle."),  # escape
    (2, "What should the driver do next?", "   "),  # no_answer
]
SCENERY = [
    (0, LIGHT, "Yes, green."),
    (0, "What is the weather like?", "\tOvercast, with wet roads.\n"),  # repeats id of row 0
    (1, "   ", "A bus stop."),  # no_question
    (1, "What is on the left side of the road?", "Parked cars and a cyclist."),
    (2, PEDESTRIANS, "Two, on the right pavement."),  # 4 images
    (2, "What type of road is this?", "A two-lane residential street."),
]
# (segment, question, [answer, answer]) per question_id.
EVALUATION = [
    (0, LIGHT, ["Yes, green.", "Yes, a temporary traffic light. It is showing green."]),
    (0, PEDESTRIANS, ["None.", "  There are no pedestrians.\n"]),
    (1, JUSTIFY, ["Driving straight, because the lane is clear.", "Cruising, road is clear."]),
    (1, "Are there any cyclists?", ["", "No."]),
    (2, "Is it raining?", [" ", ""]),  # no_answer
    (2, "What colour is the car in front?", ["Red.", "It is red."]),
]


def _hex(rng: random.Random) -> str:
    return f"{rng.getrandbits(128):032x}"


def _jpeg(number: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(encode_frame(number, WIDTH, HEIGHT)).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


def _frames(root: Path, subset: str, split: str, seg: str, number0: int, skip: int = -1) -> None:
    folder = root / subset / "images" / split / seg
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(5):
        if k != skip:
            (folder / f"{k}.jpg").write_bytes(_jpeg(number0 + k))


def _images(split: str, seg: str) -> list[str]:
    return [f"images/{split}/{seg}/{k}.jpg" for k in range(5)]


def _write(path: Path, rows: list[dict[str, Any]], index: list[int] | None = None) -> None:
    import pandas as pd
    import pyarrow as pa
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    frame = pd.DataFrame(
        rows, columns=["question_id", "segment_id", "images", "question", "answer"]
    )
    if index is not None:
        frame.index = pd.Index(index, dtype="int64")  # a non-range index: __index_level_0__
    text = pa.string()
    fields = [("question_id", text), ("segment_id", text), ("images", pa.list_(text))]
    fields += [("question", text), ("answer", text)]
    if index is not None:
        fields.append(("__index_level_0__", pa.int64()))
    table = pa.Table.from_pandas(frame, schema=pa.schema(fields), preserve_index=index is not None)
    pq.write_table(table, path)


def make_release(root: Path, *, seed: int = 0) -> None:
    """Write the synthetic release under `root` (the LingoQA raw root)."""
    rng = random.Random(seed)
    root = Path(root)
    segs = {name: [_hex(rng) for _ in range(3)] for name in ("action", "scenery", "evaluation")}
    number0 = {"action": 0, "scenery": 30, "evaluation": 60}
    for subset, split in (("action", "train"), ("scenery", "train"), ("evaluation", "val")):
        for s, seg in enumerate(segs[subset]):
            skip = 3 if (subset, s) == ("action", 1) else -1
            _frames(root, subset, split, seg, number0[subset] + 10 * s, skip=skip)

    rows = []
    for i, (s, question, answer) in enumerate(ACTION):
        images = _images("train", segs["action"][s])
        if i == 5:
            images[2] = "../../secret/2.jpg"
        rows.append(_row(_hex(rng), segs["action"][s], images, question, answer))
    _write(root / "action" / "train.parquet", rows)

    rows = []
    for i, (s, question, answer) in enumerate(SCENERY):
        images = _images("train", segs["scenery"][s])
        qid = rows[0]["question_id"] if i == 1 else _hex(rng)
        rows.append(
            _row(qid, segs["scenery"][s], images[:4] if i == 4 else images, question, answer)
        )
    _write(root / "scenery" / "train.parquet", rows)

    rows = []
    for s, question, answers in EVALUATION:
        qid, seg = _hex(rng), segs["evaluation"][s]
        rows += [_row(qid, seg, _images("val", seg), question, a) for a in answers]
    rows[1], rows[2] = rows[2], rows[1]  # question 0's second reference comes after question 1's
    _write(root / "evaluation" / "val.parquet", rows, index=[7 * i + 3 for i in range(len(rows))])


def _row(qid: str, seg: str, images: list[str], question: str, answer: str) -> dict[str, Any]:
    return {
        "question_id": qid,
        "segment_id": seg,
        "images": images,
        "question": question,
        "answer": answer,
    }
