"""CARLA / LMDrive scanner: synthetic trees of several seeds and a hand-built tree.

Expected values are computed here, independently of `wisead_data.waypoints`: from the synthetic
trajectories (`synthetic.carla.pose`) with an explicit right/forward projection, or written out
by hand.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from wisead_data.errors import AnnotationError, RawLayoutError, UsageError
from wisead_data.sources.base import ClipScan
from wisead_data.sources.carla import CarlaOptions, CarlaSource
from wisead_data.synthetic.carla import SyntheticRoute, far_node, make_release, pose, routes

Q = "Your target waypoint is {}, what are the next five passing waypoints?"
A = "The next five passing waypoints are {}."
REQUIRED_AT_F = {"gps_x", "gps_y", "theta", "far_node_x", "far_node_y"}


def scan(raw: Path, **options: object) -> dict[str, ClipScan]:
    return {c.clip_id: c for c in CarlaSource().scan(raw, CarlaOptions(**options))}


def text(points: list[tuple[float, float]]) -> tuple[str, list[list[float]]]:
    values = [[float(np.around(v, 1) + 0.0) for v in p] for p in points]
    return ", ".join(f"({x:.1f}, {y:.1f})" for x, y in values), values


def relative(route: SyntheticRoute, f: int, t_point: float | None, point=None):
    """(right, forward) metres of a point seen from the ego at frame f."""
    north, east, theta, _ = pose(route, f / 10)
    pn, pe = point if point is not None else pose(route, t_point)[:2]
    dn, de = pn - north, pe - east
    return (
        -math.sin(theta) * dn + math.cos(theta) * de,
        math.cos(theta) * dn + math.sin(theta) * de,
    )


def oracle(route: SyntheticRoute, stride: int) -> dict[int, tuple]:
    """f -> ("built", question, answer, target, waypoints) | ("reject", reason) | ("skip",)."""
    out: dict[int, tuple] = {}
    missing = dict(route.missing_keys)
    for f in range(4, route.n_frames, stride):
        futures = [f + 5 * k for k in range(1, 6)]
        if f + 25 > route.n_frames - 1:
            out[f] = ("skip",)
        elif missing.get(f) in REQUIRED_AT_F or any(
            missing.get(i) in ("gps_x", "gps_y") for i in futures
        ):
            out[f] = ("reject", "bad_measurements")
        elif f in route.nan_theta:
            out[f] = ("reject", "nan_pose")
        elif any(i in route.missing_images for i in range(f - 4, f + 1)):
            out[f] = ("reject", "missing_frame")
        else:
            tp_text, tp = text([relative(route, f, None, far_node(route, f / 10))])
            wp_text, wp = text([relative(route, f, i / 10) for i in futures])
            out[f] = ("built", Q.format(tp_text), A.format(wp_text), tp[0], wp)
    return out


# --- the synthetic tree ---------------------------------------------------------------------


@pytest.mark.parametrize(("seed", "stride"), [(0, 10), (3, 10), (5, 3), (11, 1), (2, 7)])
def test_synthetic_tree_matches_oracle(tmp_path: Path, seed: int, stride: int) -> None:
    make_release(tmp_path, seed=seed)
    clips = scan(tmp_path, stride=stride)
    specs = {r.clip_id: r for r in routes(seed) if r.in_index}
    assert sorted(clips) == sorted(specs)  # dataset_index.txt is authoritative
    source = CarlaSource()
    list(source.scan(tmp_path, CarlaOptions(stride=stride)))
    (note,) = source.notes()
    assert note.startswith("1 route folders not listed in dataset_index.txt were not read")
    assert note.endswith("routes_town04_short_w1_12_02_09_00_00")
    for clip_id, route in specs.items():
        clip, expected = clips[clip_id], oracle(route, stride)
        split = "val" if route.weather in (12, 13, 20) else "train"
        built = {s.record: s for s in (clip.task.samples if clip.task else [])}
        rejects = {r.record: r for r in clip.rejects}
        assert clip.records == len(expected) == len(range(4, route.n_frames, stride))
        assert clip.candidates == clip.records  # built + rejected + skipped
        assert clip.skipped["short_horizon"] == sum(v[0] == "skip" for v in expected.values())
        assert len(rejects) == len(clip.rejects)
        for f, want in expected.items():
            if want[0] == "skip":
                assert f not in built and f not in rejects
            elif want[0] == "reject":
                r = rejects[f]
                assert (r.reason, r.task, r.split, r.clip_id) == (
                    want[1],
                    "planning",
                    split,
                    clip_id,
                )
                assert r.sample_id == f"carla/{clip_id}/{f:04d}"
                assert clip_id in r.detail
            else:
                s = built[f]
                assert s.id == f"carla/{clip_id}/{f:04d}"
                assert (s.question, s.answer, s.references) == (want[1], want[2], [want[2]])
                assert (s.target_point, s.waypoints) == (want[3], want[4])
                assert (s.split, s.task, s.template) == (split, "planning", "carla.planning@1")
                assert s.frames == (f - 4, f - 3, f - 2, f - 1, f)
                m = s.meta
                assert (m["route"], m["weather"], m["frame"]) == (clip_id, route.weather, f)
                assert m["town"] == int(clip_id.split("town")[1][:2])
                assert np.allclose(m["waypoints_raw"], s.waypoints, atol=0.05 + 1e-9)
                assert json.loads(json.dumps(m, allow_nan=False)) == m
                measurements = (
                    "measurements_all.json" if route.measurements == "all" else "measurements"
                )
                assert s.input == f"{clip_id}/{measurements}"


def test_synthetic_defects_seed0(tmp_path: Path) -> None:
    make_release(tmp_path)
    clips = scan(tmp_path)
    a = clips["routes_town01_short_w2_11_16_08_27_10"]
    assert [s.record for s in a.task.samples] == [4, 24, 34]
    assert [(r.reason, r.record) for r in a.rejects] == [("nan_pose", 14)]
    assert "nan" not in json.dumps([s.answer for s in a.task.samples]).lower()
    b = clips["routes_town03_long_w12_11_20_10_05_44"]
    assert [(r.reason, r.record) for r in b.rejects] == [("bad_measurements", 4)]
    detail = b.rejects[0].detail
    assert (
        "routes_town03_long_w12_11_20_10_05_44/measurements/0009.json" in detail
        and "'gps_y'" in detail
    )
    for s in b.task.samples:  # the right turn
        assert s.meta["command"] == 2 and s.split == "val"
        assert all(x > 0 for x, _ in s.waypoints[1:])
    c = clips["Town05/routes_town05_long_w7_11_28_18_28_35"]
    assert [(r.reason, r.record) for r in c.rejects] == [("missing_frame", 24)]
    assert "Town05/routes_town05_long_w7_11_28_18_28_35/rgb_front/0022.jpg" in c.rejects[0].detail
    first = c.task.samples[0]  # stopped until 2.0 s, then accel a: "-0.0" never written
    acc = routes(0)[2].speed
    moved = [f"(0.0, {np.around(0.5 * acc * dt * dt, 1):.1f})" for dt in (0.4, 0.9)]
    assert first.answer == A.format(", ".join(["(0.0, 0.0)"] * 3 + moved))
    assert "-0.0" not in first.answer and "-0.0" not in first.question


def test_frame_files(tmp_path: Path) -> None:
    make_release(tmp_path)
    for clip in scan(tmp_path).values():
        if clip.task is None:
            continue
        files = clip.task.files
        indices = [f.index for f in files]
        assert indices == sorted(set(indices))
        assert set(indices) == {i for s in clip.task.samples for i in s.frames}
        assert clip.task.est_bytes == 60_000 * len(files)
        full = "rgb_full" in files[0].path
        for ff in files:
            folder = "rgb_full" if full else "rgb_front"
            assert ff.path == f"{clip.clip_id}/{folder}/{ff.index:04d}.jpg"
            assert ff.crop == ((0.0, 0.0, 1.0, 0.25) if full else None)
            assert ff.time_s == pytest.approx(ff.index / 10)
            assert (tmp_path / ff.path).is_file()
        assert {s.meta["image_folder"] for s in clip.task.samples} == {folder}


def test_discovery_without_index(tmp_path: Path) -> None:
    make_release(tmp_path)
    (tmp_path / "dataset_index.txt").unlink()
    (tmp_path / "routes_not_a_route").mkdir()  # no measurements: not a route
    (tmp_path / "Town05" / "notes").mkdir()
    clips = scan(tmp_path)
    assert sorted(clips) == sorted(r.clip_id for r in routes(0))
    e = clips["routes_town04_short_w1_12_02_09_00_00"]  # 20 frames: grid 4, 14, no horizon
    source = CarlaSource()
    list(source.scan(tmp_path, CarlaOptions()))
    assert source.notes() == [
        "no dataset_index.txt: 5 route folders discovered (routes_* with measurements)"
    ]
    assert (e.task, e.rejects, e.records, dict(e.skipped)) == (None, [], 2, {"short_horizon": 2})


def test_val_weathers_override(tmp_path: Path) -> None:
    make_release(tmp_path)
    for value in ((2,), [2], "2"):
        clips = scan(tmp_path, val_weathers=value)
        splits = {cid: {s.split for s in c.task.samples} for cid, c in clips.items()}
        assert splits["routes_town01_short_w2_11_16_08_27_10"] == {"val"}
        assert splits["routes_town03_long_w12_11_20_10_05_44"] == {"train"}
        assert {r.split for r in clips["routes_town03_long_w12_11_20_10_05_44"].rejects} == {
            "train"
        }
    assert CarlaOptions(val_weathers="12, 13,20").val_weathers == (12, 13, 20)
    assert CarlaOptions().to_dict() == {"stride": 10, "val_weathers": [12, 13, 20]}


@pytest.mark.parametrize("stride", [0, -3, 2.5, True, "10"])
def test_bad_stride_is_a_usage_error(stride: object) -> None:
    with pytest.raises(UsageError, match="--stride"):
        CarlaOptions(stride=stride)  # type: ignore[arg-type]
    with pytest.raises(UsageError, match="--val-weathers"):
        CarlaOptions(val_weathers=("wet",))  # type: ignore[arg-type]


def test_layout_errors(tmp_path: Path) -> None:
    with pytest.raises(RawLayoutError, match="not a folder"):
        list(CarlaSource().scan(tmp_path / "absent", CarlaOptions()))
    with pytest.raises(RawLayoutError, match="found none"):
        list(CarlaSource().scan(tmp_path, CarlaOptions()))
    (tmp_path / "dataset_index.txt").write_text("routes_town01_x_w1_1_1_1_1_1/ many\n")
    with pytest.raises(AnnotationError, match="line 1"):
        list(CarlaSource().scan(tmp_path, CarlaOptions()))


def test_source_class_attributes() -> None:
    assert (CarlaSource.name, CarlaSource.tasks, CarlaSource.splits) == (
        "carla",
        ("planning",),
        ("train", "val"),
    )
    assert CarlaSource.Options is CarlaOptions and "rgb_full" in CarlaSource.layout


# --- a hand-built tree with hand-computed answers ------------------------------------------

H1 = "routes_town07_short_w20_01_02_03_04_05"  # val; facing east; _all.json + rgb_front
H2 = "Town10/routes_town10_long_w3_02_02_02_02_02"  # train; facing south; %04d.json + rgb_full
H3 = "routes_town01_short_w4_03_03_03_03_03"  # corrupt measurements_all.json, index says 47
H4 = "routes_town02_short_w5_04_04_04_04_04"  # listed (30 frames), folder absent
H5 = "routes_town03_short_w6_05_05_05_05_05"  # images only, index line without a count


def write_hand_tree(raw: Path) -> None:
    east = math.pi / 2
    h1 = [
        {
            "gps_x": 100 - 0.04 * i,
            "gps_y": 200 + 0.6 * i,
            "theta": east,
            "speed": 6.0,
            "command": 4,
            "far_node_x": 100 - 0.04 * i - 4,
            "far_node_y": 200 + 0.6 * i + 30,
            "x_command": 100 - 0.04 * i - 4,
            "y_command": 200 + 0.6 * i + 30,
        }
        for i in range(50)
    ]
    h1[14]["theta"] = float("nan")
    (raw / H1 / "rgb_front").mkdir(parents=True)
    (raw / H1 / "measurements_all.json").write_text(json.dumps(h1))
    for i in range(50):
        if i != 21:
            (raw / H1 / "rgb_front" / f"{i:04d}.jpg").write_bytes(b"jpeg %d" % i)

    (raw / H2 / "measurements").mkdir(parents=True)
    (raw / H2 / "rgb_full").mkdir()
    for i in range(41):  # 1 m/frame south, 0.1 m/frame east (= to the left); target via x_command
        m = {
            "gps_x": -1.0 * i,
            "gps_y": 0.1 * i,
            "theta": math.pi,
            "speed": 10.0,
            "command": 1,
            "x_command": -1.0 * i - 40,
            "y_command": 0.1 * i + 3,
        }
        if i == 14:
            del m["theta"]
        (raw / H2 / "measurements" / f"{i:04d}.json").write_text(json.dumps(m))
        (raw / H2 / "rgb_full" / f"{i:04d}.jpg").write_bytes(b"full %d" % i)

    (raw / H3 / "rgb_front").mkdir(parents=True)
    (raw / H3 / "measurements_all.json").write_text('[{"gps_x": 1.0,')
    (raw / H5 / "rgb_front").mkdir(parents=True)
    (raw / "routes_town04_short_w9_06_06_06_06_06").mkdir()  # not listed: not an input
    (raw / "dataset_index.txt").write_text(
        f"{H1}/ 50\n{H2}/ 41\n\n{H3}/ 47\n{H4}/ 30\n{H5}/\n../outside/ 40\n{H1}/ 50\n"
    )


def test_hand_built_tree(tmp_path: Path) -> None:
    write_hand_tree(tmp_path)
    clips = scan(tmp_path)
    assert sorted(clips) == sorted([H1, H2, H3, H4, H5, "../outside"])

    h1 = clips[H1]  # grid 4 14 24 34 44; horizon needs f <= 24
    (s,) = h1.task.samples
    assert s.id == f"carla/{H1}/0004" and s.split == "val" and s.frames == (0, 1, 2, 3, 4)
    assert (
        s.question
        == "Your target waypoint is (4.0, 30.0), what are the next five passing waypoints?"
    )
    assert s.answer == (
        "The next five passing waypoints are (0.2, 3.0), (0.4, 6.0), (0.6, 9.0), "
        "(0.8, 12.0), (1.0, 15.0)."
    )
    assert s.target_point == [4.0, 30.0]
    assert s.waypoints == [[0.2, 3.0], [0.4, 6.0], [0.6, 9.0], [0.8, 12.0], [1.0, 15.0]]
    assert (s.meta["town"], s.meta["weather"], s.meta["speed"], s.meta["command"]) == (
        7,
        20,
        6.0,
        4,
    )
    assert s.meta["target_raw"] == pytest.approx([4.0, 30.0])
    assert s.input == f"{H1}/measurements_all.json" and s.record == 4
    assert [(r.reason, r.record) for r in h1.rejects] == [("nan_pose", 14), ("missing_frame", 24)]
    assert f"{H1}/rgb_front/0021.jpg" in h1.rejects[1].detail
    assert dict(h1.skipped) == {"short_horizon": 2} and h1.records == 5
    assert [f.index for f in h1.task.files] == [0, 1, 2, 3, 4]
    assert h1.task.files[0].path == f"{H1}/rgb_front/0000.jpg" and h1.task.files[0].crop is None

    h2 = clips[H2]  # grid 4 14 24 34; horizon needs f <= 15
    (s,) = h2.task.samples
    assert s.id == f"carla/{H2}/0004" and s.split == "train"
    assert (
        s.question
        == "Your target waypoint is (-3.0, 40.0), what are the next five passing waypoints?"
    )
    assert s.answer == (
        "The next five passing waypoints are (-0.5, 5.0), (-1.0, 10.0), "
        "(-1.5, 15.0), (-2.0, 20.0), (-2.5, 25.0)."
    )
    assert s.meta["town"] == 10 and s.input == f"{H2}/measurements"
    assert h2.task.files[4].path == f"{H2}/rgb_full/0004.jpg"
    assert h2.task.files[4].crop == (0.0, 0.0, 1.0, 0.25)
    (r,) = h2.rejects
    assert (r.reason, r.record, r.input) == ("bad_measurements", 14, f"{H2}/measurements")
    assert f"{H2}/measurements/0014.json" in r.detail and "'theta'" in r.detail
    assert dict(h2.skipped) == {"short_horizon": 2} and h2.records == 4

    h3 = clips[H3]  # unreadable: one reject per grid position with a horizon (index: 47 frames)
    assert h3.task is None and h3.records == 5 and dict(h3.skipped) == {"short_horizon": 3}
    assert [(r.reason, r.record) for r in h3.rejects] == [
        ("bad_measurements", 4),
        ("bad_measurements", 14),
    ]
    assert all(f"{H3}/measurements_all.json" in r.detail and r.split == "train" for r in h3.rejects)

    h4 = clips[H4]
    assert [(r.reason, r.record) for r in h4.rejects] == [("bad_measurements", 4)]
    assert "missing" in h4.rejects[0].detail and h4.records == 3
    h5 = clips[H5]  # frame count unknowable: one reject for the route
    assert [(r.reason, r.record, r.sample_id) for r in h5.rejects] == [
        ("bad_measurements", None, None)
    ]
    assert "measurements_all.json" in h5.rejects[0].detail and h5.candidates == 1
    escape = clips["../outside"]
    assert [r.reason for r in escape.rejects] == ["path_escape"]
    for clip in clips.values():
        assert clip.candidates == max(clip.records, 1)


def test_scan_is_deterministic_and_relative(tmp_path: Path) -> None:
    make_release(tmp_path / "a", seed=4)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    first = [
        (c.clip_id, c.task, c.rejects, c.skipped)
        for c in CarlaSource().scan(tmp_path / "a", CarlaOptions())
    ]
    again = [
        (c.clip_id, c.task, c.rejects, c.skipped)
        for c in CarlaSource().scan(tmp_path / "b", CarlaOptions())
    ]
    assert first == again
    assert [c[0] for c in first] == sorted(c[0] for c in first)
