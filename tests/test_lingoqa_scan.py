"""LingoQA scanner: synthetic release and a hand-built tree with independent expected values."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wisead_data.errors import AnnotationError, RawLayoutError, UsageError
from wisead_data.sources.base import ClipScan, Reject, SampleSpec
from wisead_data.sources.lingoqa import LingoQAOptions, LingoQASource
from wisead_data.synthetic.lingoqa import make_release

JUSTIFY = (
    'What is the current action and its justification? Answer in the form "action, justification".'
)


def scan(raw: Path, **options: Any) -> list[ClipScan]:
    return list(LingoQASource().scan(raw, LingoQAOptions(**options)))


def samples_of(scans: list[ClipScan]) -> dict[str, SampleSpec]:
    out = {s.id: s for c in scans if c.task for s in c.task.samples}
    assert len(out) == sum(len(c.task.samples) for c in scans if c.task), "duplicate sample ids"
    return out


def rejects_of(scans: list[ClipScan]) -> list[Reject]:
    return [r for c in scans for r in c.rejects]


def write_parquet(path: Path, rows: list[dict[str, Any]], schema: pa.Schema | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(rows, schema=schema), path)


def imgs(split: str, seg: str, prefix: str = "") -> list[str]:
    return [f"{prefix}images/{split}/{seg}/{k}.jpg" for k in range(5)]


# --- synthetic release ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("lingoqa")
    make_release(root, seed=3)
    return root


def read(root: Path, rel: str) -> pd.DataFrame:
    return pd.read_parquet(root / rel)


def test_synthetic_release_layout(synth: Path) -> None:
    val = pq.read_table(synth / "evaluation/val.parquet")
    assert "__index_level_0__" in val.column_names
    assert val.schema.field("images").type == pa.list_(pa.string())
    df = val.to_pandas()
    assert (df.groupby("question_id").size() == 2).all()
    assert all(len(q) == 32 and int(q, 16) >= 0 for q in df["question_id"])
    assert (synth / "action" / "images" / "train").is_dir()
    assert (synth / "evaluation" / "images" / "val").is_dir()


def test_synthetic_train_samples_exact(synth: Path) -> None:
    scans = scan(synth)
    got = samples_of(scans)
    for subset, task in (("action", "action"), ("scenery", "scenery")):
        df = read(synth, f"{subset}/train.parquet")
        rejected = {r.record for r in rejects_of(scans) if r.input == f"{subset}/train.parquet"}
        seen: Counter[str] = Counter()
        for i, row in df.iterrows():
            seen[row.question_id] += 1
            sid = f"lingoqa/{subset}/{row.question_id}"
            sid += f"-{seen[row.question_id]}" if seen[row.question_id] > 1 else ""
            if i in rejected:
                assert sid not in got
                continue
            s = got[sid]
            assert (s.task, s.split, s.record, s.input) == (
                task,
                "train",
                i,
                f"{subset}/train.parquet",
            )
            assert s.question == row.question.strip()
            assert s.answer == row.answer.strip() and s.references == [s.answer]
            assert s.frames == (0, 1, 2, 3, 4)
            assert s.template == f"lingoqa.{task}@1"
            assert s.meta == {
                "question_id": row.question_id,
                "segment_id": row.segment_id,
                "subset": subset,
            }
    questions = {s.question for s in got.values()}
    assert JUSTIFY in questions
    answers = {s.answer for s in got.values()}
    assert "Slowing down, because a pedestrian is crossing ahead." in answers
    assert "Overcast, with wet roads." in answers
    assert sum(1 for s in got.values() if s.id.endswith("-2")) == 1


def test_synthetic_eval_grouping(synth: Path) -> None:
    scans = scan(synth)
    df = read(synth, "evaluation/val.parquet")
    got = {k: v for k, v in samples_of(scans).items() if k.startswith("lingoqa/evaluation/")}
    assert len(got) == 5  # 6 question ids, one with only blank answers
    by_q = {s.question: s for s in got.values()}
    light = by_q["Is there a traffic light? If yes, what color is displayed?"]
    assert light.references == [
        "Yes, green.",
        "Yes, a temporary traffic light. It is showing green.",
    ]
    assert light.answer == "Yes, green."
    assert (light.task, light.split, light.template) == ("eval", "val", "lingoqa.eval@1")
    assert light.meta["rows"] == 2
    assert by_q["How many pedestrians can be seen?"].references == [
        "None.",
        "There are no pedestrians.",
    ]
    assert by_q["Are there any cyclists?"].references == ["No."]
    assert by_q["Are there any cyclists?"].meta["empty_answers"] == 1
    assert JUSTIFY in by_q
    for s in got.values():
        rows = df[df.question_id == s.meta["question_id"]]
        assert s.references == [a.strip() for a in rows.answer if a.strip()]
        assert s.id == f"lingoqa/evaluation/{s.meta['question_id']}"
        assert "__index_level_0__" not in s.meta and "index" not in s.meta
    # record = position of the group's first row in the file (not the stored pandas index)
    positions = {q: i for i, q in reversed(list(enumerate(df.question_id)))}
    for s in got.values():
        assert s.record == positions[s.meta["question_id"]]


def test_synthetic_rejects_and_accounting(synth: Path) -> None:
    scans = scan(synth)
    rejects = rejects_of(scans)
    assert Counter((r.input, r.reason) for r in rejects) == {
        ("action/train.parquet", "path_escape"): 1,
        ("action/train.parquet", "no_answer"): 1,
        ("scenery/train.parquet", "no_question"): 1,
        ("scenery/train.parquet", "bad_record"): 1,
        ("evaluation/val.parquet", "no_answer"): 1,
    }
    for r in rejects:
        assert r.detail and r.clip_id and r.sample_id and r.record is not None
    rows = {
        rel: len(read(synth, rel))
        for rel in ("action/train.parquet", "scenery/train.parquet", "evaluation/val.parquet")
    }
    assert sum(c.records for c in scans) == sum(rows.values())
    n_qids = read(synth, "evaluation/val.parquet").question_id.nunique()
    built = len(samples_of(scans))
    assert built + len(rejects) == sum(c.candidates for c in scans)
    assert (
        sum(c.candidates for c in scans)
        == rows["action/train.parquet"] + rows["scenery/train.parquet"] + n_qids
    )


def test_synthetic_frames_planned_not_statted(synth: Path) -> None:
    scans = scan(synth)
    assert [c.clip_id for c in scans if c.clip_id.startswith("action/")] == sorted(
        c.clip_id for c in scans if c.clip_id.startswith("action/")
    )
    assert len(scans) == 9
    missing = 0
    for c in scans:
        assert c.task is not None and c.task.samples
        subset, seg = c.clip_id.split("/")
        split = "val" if subset == "evaluation" else "train"
        assert [f.path for f in c.task.files] == [
            f"{subset}/images/{split}/{seg}/{k}.jpg" for k in range(5)
        ]
        assert [(f.index, f.time_s) for f in c.task.files] == [(k, float(k)) for k in range(5)]
        assert c.task.est_bytes == 5 * 120_000 + 500 * len(c.task.samples)
        missing += sum(not (synth / f.path).is_file() for f in c.task.files)
    assert missing == 1  # the synthetic missing frame is planned; the executor rejects it


def test_seed_changes_ids_not_structure(tmp_path: Path) -> None:
    make_release(tmp_path / "a", seed=0)
    make_release(tmp_path / "b", seed=0)
    make_release(tmp_path / "c", seed=1)
    for rel in ("action/train.parquet", "evaluation/val.parquet"):
        assert read(tmp_path / "a", rel).equals(read(tmp_path / "b", rel))
    a, c = samples_of(scan(tmp_path / "a")), samples_of(scan(tmp_path / "c"))
    assert len(a) == len(c) and set(a) != set(c)
    assert sorted(s.question for s in a.values()) == sorted(s.question for s in c.values())


# --- hand-built tree ------------------------------------------------------------------------


@pytest.fixture()
def hand(tmp_path: Path) -> Path:
    def row(qid: Any, seg: Any, images: Any, question: Any, answer: Any) -> dict[str, Any]:
        return {
            "question_id": qid,
            "segment_id": seg,
            "images": images,
            "question": question,
            "answer": answer,
        }

    action = [
        row("q1", "s1", imgs("train", "s1"), "  Is the road wet? ", " Yes. "),  # 0
        row("q1", "s1", imgs("train", "s1"), "Is the road wet?", "No."),  # 1 -> q1-2
        row("q2", "s1", imgs("train", "s9"), "Who?", "Me."),  # 2 images disagree
        row("q3", "s2", imgs("train", "s2")[:4] + ["/etc/passwd"], "A?", "B."),  # 3 absolute
        row("q4", "s2", ["../scenery/images/train/x/0.jpg"] * 5, "A?", "B."),  # 4 other subset
        row(None, "s2", imgs("train", "s2"), "A?", "B."),  # 5 no question_id
        row("q6", "s3", None, "A?", "B."),  # 6 no images
        row("q7", "s3", imgs("train", "s3"), None, "B."),  # 7 null question
        row("q8", "s3", imgs("train", "s3"), "C?", ""),  # 8 empty answer
        row("q9", "s3", imgs("train", "s3", "./"), 'Say "hi"?', "Hi\n"),  # 9 ./ normalised
        row("q10", "", imgs("train", "s3"), "A?", "B."),  # 10 empty segment_id
    ]
    write_parquet(tmp_path / "action/train.parquet", action)
    val = [
        row("e1", "v1", imgs("val", "v1"), "Q one?", "A1"),  # 0
        row("e2", "v1", imgs("val", "v1"), "Q two?", "  "),  # 1
        row("e1", "v1", imgs("val", "v1"), " Q one? ", "A1 second"),  # 2
        row("e2", "v1", imgs("val", "v1"), "Q two?", "B"),  # 3
        row("e1", "v2", imgs("val", "v2"), "Q one?", "X"),  # 4 segment differs from e1's first
        row("e3", "v2", imgs("val", "v2"), "Q three?", ""),  # 5
        row("e3", "v2", imgs("val", "v2"), "Q three?", None),  # 6 -> e3 no_answer
        row("e4", "v2", imgs("val", "v2"), "Q four?", "D"),  # 7 first row of e4 (segment v2)
        row("e4", "v1", imgs("val", "v1"), "Q four?", "E"),  # 8 split off (v1 seen before v2)
    ]
    for i, r in enumerate(val):
        r["__index_level_0__"] = 100 + i
        r["extra"] = "ignored"
    write_parquet(tmp_path / "evaluation/val.parquet", val)
    return tmp_path


def test_hand_tree_train(hand: Path) -> None:
    src = LingoQASource()
    scans = list(src.scan(hand, LingoQAOptions()))
    assert src.missing_subsets == ("scenery",)
    got = samples_of(scans)
    train = {k: v for k, v in got.items() if k.startswith("lingoqa/action/")}
    assert sorted(train) == ["lingoqa/action/q1", "lingoqa/action/q1-2", "lingoqa/action/q9"]
    assert (train["lingoqa/action/q1"].question, train["lingoqa/action/q1"].answer) == (
        "Is the road wet?",
        "Yes.",
    )
    assert train["lingoqa/action/q1-2"].answer == "No."
    assert train["lingoqa/action/q1-2"].record == 1
    assert (train["lingoqa/action/q9"].question, train["lingoqa/action/q9"].answer) == (
        'Say "hi"?',
        "Hi",
    )
    clips = {c.clip_id: c for c in scans}
    assert [f.path for f in clips["action/s3"].task.files] == [  # type: ignore[union-attr]
        f"action/images/train/s3/{k}.jpg" for k in range(5)
    ]
    rejects = {r.record: r for r in rejects_of(scans) if r.input == "action/train.parquet"}
    assert {k: r.reason for k, r in rejects.items()} == {
        2: "bad_record",
        3: "path_escape",
        4: "path_escape",
        5: "bad_record",
        6: "bad_record",
        7: "no_question",
        8: "no_answer",
        10: "bad_record",
    }
    assert "images[4]" in rejects[3].detail and "/etc/passwd" in rejects[3].detail
    assert rejects[2].clip_id == "action/s1" and rejects[2].sample_id == "lingoqa/action/q2"
    assert rejects[5].sample_id is None and "question_id" in rejects[5].detail
    assert rejects[10].clip_id is None and "segment_id" in rejects[10].detail
    assert all((r.task, r.split) == ("action", "train") for r in rejects.values())
    action_scans = [c for c in scans if c.clip_id.startswith("action/")]
    assert sum(c.records for c in action_scans) == 11
    assert sum(c.candidates for c in action_scans) == 11


def test_hand_tree_eval(hand: Path) -> None:
    scans = scan(hand, subsets=("evaluation",))
    assert all(c.clip_id.startswith("evaluation/") for c in scans)
    got = samples_of(scans)
    assert sorted(got) == [
        "lingoqa/evaluation/e1",
        "lingoqa/evaluation/e2",
        "lingoqa/evaluation/e4",
    ]
    e1, e2 = got["lingoqa/evaluation/e1"], got["lingoqa/evaluation/e2"]
    assert (e1.question, e1.answer, e1.references, e1.record) == (
        "Q one?",
        "A1",
        ["A1", "A1 second"],
        0,
    )
    assert e1.meta == {
        "question_id": "e1",
        "segment_id": "v1",
        "subset": "evaluation",
        "rows": 2,
        "empty_answers": 0,
    }
    assert (e2.answer, e2.references, e2.record, e2.meta["empty_answers"]) == ("B", ["B"], 1, 1)
    assert (e1.task, e1.split, e1.input) == ("eval", "val", "evaluation/val.parquet")
    rejects = {r.record: r for r in rejects_of(scans)}
    assert {k: r.reason for k, r in rejects.items()} == {
        4: "bad_record",
        5: "no_answer",
        8: "bad_record",
    }
    assert rejects[4].clip_id == "evaluation/v2" and "segment_id" in rejects[4].detail
    assert rejects[5].sample_id == "lingoqa/evaluation/e3"
    e4 = got["lingoqa/evaluation/e4"]
    assert (e4.answer, e4.references, e4.record, e4.meta["segment_id"]) == ("D", ["D"], 7, "v2")
    assert rejects[8].clip_id == "evaluation/v1" and "record 7" in rejects[8].detail
    assert sum(c.records for c in scans) == 9
    assert sum(c.candidates for c in scans) == 6  # 4 question ids + 2 split-off rows
    assert sum(c.candidates for c in scans) == len(got) + len(rejects)


def test_missing_columns_error(tmp_path: Path) -> None:
    write_parquet(
        tmp_path / "action/train.parquet",
        [{"question_id": "q", "segment_id": "s", "question": "Q?"}],
    )
    with pytest.raises(AnnotationError) as err:
        scan(tmp_path)
    msg = str(err.value)
    assert "action/train.parquet" in msg
    assert "missing required column(s) images, answer" in msg
    assert "found question_id, segment_id, question" in msg


def test_no_subset_present(tmp_path: Path) -> None:
    with pytest.raises(RawLayoutError) as err:
        scan(tmp_path)
    for rel in ("action/train.parquet", "scenery/train.parquet", "evaluation/val.parquet"):
        assert rel in str(err.value)
    (tmp_path / "LingoQA").mkdir()
    with pytest.raises(RawLayoutError, match="pass --raw"):
        scan(tmp_path)


def test_unknown_subset_option(synth: Path) -> None:
    with pytest.raises(UsageError, match="unknown"):
        scan(synth, subsets=("actions",))


def test_corrupt_parquet(tmp_path: Path) -> None:
    (tmp_path / "scenery").mkdir()
    (tmp_path / "scenery/train.parquet").write_bytes(b"not a parquet file")
    with pytest.raises(AnnotationError, match="scenery/train.parquet: cannot read as parquet"):
        scan(tmp_path)


def test_non_string_images_column(tmp_path: Path) -> None:
    write_parquet(
        tmp_path / "scenery/train.parquet",
        [
            {
                "question_id": "q",
                "segment_id": "s",
                "images": "images/train/s/0.jpg",
                "question": "Q?",
                "answer": "A.",
            }
        ],
    )
    scans = scan(tmp_path)
    assert [r.reason for r in rejects_of(scans)] == ["bad_record"]
    assert scans[0].task is None and scans[0].records == 1 and scans[0].candidates == 1


def test_corrupt_row_group_is_one_error_naming_the_file(tmp_path: Path) -> None:
    make_release(tmp_path)
    path = tmp_path / "action" / "train.parquet"
    table = pq.read_table(path)
    pq.write_table(pa.concat_tables([table] * 500), path, row_group_size=500)
    data = bytearray(path.read_bytes())
    data[len(data) // 2 : len(data) // 2 + 2000] = bytes(2000)  # a zeroed stretch mid-file
    path.write_bytes(bytes(data))
    with pytest.raises(AnnotationError) as err:
        list(LingoQASource().scan(tmp_path, LingoQAOptions()))
    message = str(err.value)
    assert message.startswith(f"{path}: unreadable after row ")
    assert message.endswith("; expected the LingoQA action parquet file: download it again")
    assert "\n" not in message
