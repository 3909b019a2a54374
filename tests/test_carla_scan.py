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
    """f -> ("built", question, answer, target, waypoints) | ("reject", reason) | ("skip",).

    A sample whose window has a missing image is built at scan: the executor rejects it
    (`missing_frame`) when it cannot read the file."""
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
    # no rgb_front/0022.jpg: the sample at 24 is planned; the executor rejects it (missing_frame)
    assert c.rejects == [] and [s.record for s in c.task.samples] == [4, 14, 24]
    (f22,) = [f for f in c.task.files if f.index == 22]
    assert (f22.path, f22.crop) == (
        "Town05/routes_town05_long_w7_11_28_18_28_35/rgb_front/0022.jpg",
        None,
    )
    assert not (tmp_path / f22.path).exists()
    first = c.task.samples[0]  # stopped until 2.0 s, then accel a: "-0.0" never written
    acc = routes(0)[2].speed
    moved = [f"(0.0, {np.around(0.5 * acc * dt * dt, 1):.1f})" for dt in (0.4, 0.9)]
    assert first.answer == A.format(", ".join(["(0.0, 0.0)"] * 3 + moved))
    assert "-0.0" not in first.answer and "-0.0" not in first.question


def test_frame_files(tmp_path: Path) -> None:
    make_release(tmp_path)
    missing = {r.clip_id: r.missing_images for r in routes(0)}
    for clip in scan(tmp_path).values():
        if clip.task is None:
            continue
        files = clip.task.files
        indices = [f.index for f in files]
        assert indices == sorted(set(indices))
        assert set(indices) == {i for s in clip.task.samples for i in s.frames}
        assert clip.task.est_bytes == 100_000 * len(files)  # ~ a q95 800x600 JPEG
        full = "rgb_full" in files[0].path
        for ff in files:
            folder = "rgb_full" if full else "rgb_front"
            assert ff.path == f"{clip.clip_id}/{folder}/{ff.index:04d}.jpg"
            assert ff.crop == ((0.0, 0.0, 1.0, 0.25) if full else None)
            assert ff.time_s == pytest.approx(ff.index / 10)
            assert (tmp_path / ff.path).is_file() == (ff.index not in missing[clip.clip_id])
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


@pytest.mark.parametrize(
    ("value", "shown"),
    [((25,), "25"), ([12, 25], "25"), ("12,13,20,21", "21"), ("-1, 3", "-1"), ((30, 99), "30,99")],
)
def test_val_weathers_outside_0_20_are_a_usage_error(value: object, shown: str) -> None:
    with pytest.raises(UsageError) as info:
        CarlaOptions(val_weathers=value)  # type: ignore[arg-type]
    assert str(info.value) == (
        f"--val-weathers {shown}: CARLA weather ids are 0..20 (0 = ClearNoon ... 20 = "
        "HardRainNight). Fix: pass ids in 0..20, e.g. --val-weathers 12,13,20 (LMDrive's "
        "validation weathers)."
    )


def test_val_weathers_accepted_forms() -> None:
    assert CarlaOptions(val_weathers=(20, 0, 0)).val_weathers == (0, 20)
    assert CarlaOptions(val_weathers=[12, 13, 20]).val_weathers == (12, 13, 20)
    assert CarlaOptions(val_weathers="12,13,20").val_weathers == (12, 13, 20)
    assert CarlaOptions(val_weathers=()).val_weathers == ()
    for bad in ((12.5,), (True,), 12):
        with pytest.raises(UsageError, match="--val-weathers must be weather ids 0-20"):
            CarlaOptions(val_weathers=bad)  # type: ignore[arg-type]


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
    s = h1.task.samples[0]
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
    assert [(r.reason, r.record) for r in h1.rejects] == [("nan_pose", 14)]
    assert [s.record for s in h1.task.samples] == [4, 24]  # 24: no 0021.jpg, the executor's reject
    assert dict(h1.skipped) == {"short_horizon": 2} and h1.records == 5
    assert [f.index for f in h1.task.files] == [0, 1, 2, 3, 4, 20, 21, 22, 23, 24]
    assert all(f.path == f"{H1}/rgb_front/{f.index:04d}.jpg" for f in h1.task.files)
    assert {f.crop for f in h1.task.files} == {None}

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

    h4 = clips[H4]  # listed, folder not on disk: a partial download, not bad measurements
    assert h4.task is None and h4.records == 3 and dict(h4.skipped) == {"short_horizon": 2}
    (r,) = h4.rejects
    assert (r.reason, r.record, r.detail) == (
        "missing_route",
        4,
        f"{H4}/: route folder missing (listed in dataset_index.txt line 5). Fix: extract its "
        "tarball or drop the line",
    )
    assert (r.task, r.split, r.clip_id, r.sample_id, r.input) == (
        "planning",
        "train",
        H4,
        f"carla/{H4}/0004",
        None,
    )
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


# --- dataset_index.txt: HF folder nesting, spellings, encoding ------------------------------


def town_folder(clip_id: str) -> str:
    """`Town01/routes_town01_...` for a route folder name (the HF release's data/TownXX/)."""
    name = clip_id.rsplit("/", 1)[-1]
    return f"Town{name.split('town')[1][:2]}/{name}"


def hf_layout(raw: Path, seed: int = 0) -> dict[str, str]:
    """The synthetic release re-nested as extracted from HF (TownXX/<route>/) with LMDrive's
    bare-name index; returns original clip id -> clip id on disk."""
    make_release(raw, seed=seed)
    moved = {}
    for route in routes(seed):
        new = town_folder(route.clip_id)
        if new != route.clip_id:
            (raw / new).parent.mkdir(exist_ok=True)
            shutil.move(raw / route.clip_id, raw / new)
        moved[route.clip_id] = new
    bare = [f"{r.clip_id.rsplit('/', 1)[-1]}/ {r.n_frames}\n" for r in routes(seed) if r.in_index]
    (raw / "dataset_index.txt").write_text("".join(bare))
    return moved


def outcome(clip: ClipScan) -> tuple:
    """A clip's samples and rejects with its clip id taken out (to compare two layouts)."""
    samples = [
        (s.record, s.question, s.answer, s.split, s.frames, s.meta["image_folder"])
        for s in (clip.task.samples if clip.task else [])
    ]
    rejects = [(r.reason, r.record, r.split) for r in clip.rejects]
    return samples, rejects, dict(clip.skipped), clip.records


def test_index_bare_names_found_under_town_folders(tmp_path: Path) -> None:
    make_release(tmp_path / "flat")
    moved = hf_layout(tmp_path / "hf")
    flat = scan(tmp_path / "flat")
    source = CarlaSource()
    hf = {c.clip_id: c for c in source.scan(tmp_path / "hf", CarlaOptions())}
    listed = [r.clip_id for r in routes(0) if r.in_index]
    assert sorted(hf) == sorted(moved[c] for c in listed)  # the real paths on disk
    assert sorted(hf) == [
        "Town01/routes_town01_short_w2_11_16_08_27_10",
        "Town02/routes_town02_short_w13_12_01_14_30_00",
        "Town03/routes_town03_long_w12_11_20_10_05_44",
        "Town05/routes_town05_long_w7_11_28_18_28_35",
    ]
    for old in listed:
        clip = hf[moved[old]]
        assert outcome(clip) == outcome(flat[old])
        assert all(s.id.startswith(f"carla/{moved[old]}/") for s in clip.task.samples)
        assert all(s.meta["route"] == moved[old] for s in clip.task.samples)
        assert all(f.path.startswith(f"{moved[old]}/") for f in clip.task.files)
        assert all(r.clip_id == moved[old] for r in clip.rejects)
    assert sum(len(c.task.samples) for c in hf.values()) == 12  # 11 + 1 missing_frame
    assert sorted(r.reason for c in hf.values() for r in c.rejects) == [
        "bad_measurements",
        "nan_pose",
    ]  # + missing_frame at execution (test_carla_build)
    assert source.notes() == [
        "4 routes listed in dataset_index.txt were found by folder name (e.g. "
        "routes_town01_short_w2_11_16_08_27_10/ at Town01/routes_town01_short_w2_11_16_08_27_10/, "
        "as the HF release extracts them)",
        "1 route folders not listed in dataset_index.txt were not read (the index is "
        "authoritative; LMDrive leaves out routes under 32 frames), e.g. "
        "Town04/routes_town04_short_w1_12_02_09_00_00",
    ]


def test_index_name_match_must_be_unique(tmp_path: Path) -> None:
    moved = hf_layout(tmp_path)
    a = moved["routes_town01_short_w2_11_16_08_27_10"]
    b = moved["routes_town02_short_w13_12_01_14_30_00"]
    shutil.copytree(tmp_path / a, tmp_path / "mirror" / a.split("/")[1])  # a 2nd routes_town01
    shutil.copytree(tmp_path / b, tmp_path / "mirror" / b.split("/")[1])  # a 2nd routes_town02
    (tmp_path / "dataset_index.txt").write_text(
        f"{a.split('/')[1]}/ 60\n{b}/ 40\nTown02/{b.split('/')[1]}/ 40\n"
        "routes_town09_short_w3_01_01_01_01_01/ 40\n"
    )
    source = CarlaSource()
    clips = {c.clip_id: c for c in source.scan(tmp_path, CarlaOptions())}
    # the bare town01 name is ambiguous; the listed Town02/ path exists as written
    assert sorted(clips) == [
        "Town02/routes_town02_short_w13_12_01_14_30_00",
        "routes_town01_short_w2_11_16_08_27_10",
        "routes_town09_short_w3_01_01_01_01_01",
    ]
    amb = clips["routes_town01_short_w2_11_16_08_27_10"]  # grid 4..54, horizon f <= 34
    assert [(r.reason, r.record) for r in amb.rejects] == [
        ("missing_route", f) for f in (4, 14, 24, 34)
    ]
    assert amb.rejects[0].detail == (
        "routes_town01_short_w2_11_16_08_27_10/: route folder missing (listed in "
        "dataset_index.txt line 1), and 2 folders of that name exist: "
        "Town01/routes_town01_short_w2_11_16_08_27_10, "
        "mirror/routes_town01_short_w2_11_16_08_27_10. Fix: list the route by its path "
        "relative to the raw root"
    )
    absent = clips["routes_town09_short_w3_01_01_01_01_01"]  # no folder of that name at all
    assert {r.reason for r in absent.rejects} == {"missing_route"}
    assert absent.rejects[0].detail == (
        "routes_town09_short_w3_01_01_01_01_01/: route folder missing (listed in "
        "dataset_index.txt line 4). Fix: extract its tarball or drop the line"
    )
    assert len(clips[b].task.samples) > 0
    assert not any("found by folder name" in n for n in source.notes())

    # a listed parent/name path that is missing matches the one folder ending in it
    (tmp_path / "data").mkdir()
    shutil.move(tmp_path / "Town01", tmp_path / "data" / "Town01")  # + mirror/routes_town01_...
    (tmp_path / "dataset_index.txt").write_text(f"Town01/{a.split('/')[1]}/ 60\n")
    (clip,) = CarlaSource().scan(tmp_path, CarlaOptions())
    assert clip.clip_id == f"data/{a}" and len(clip.task.samples) == 3


def test_index_spellings_of_one_route_are_one_clip(tmp_path: Path) -> None:
    moved = hf_layout(tmp_path)
    town05 = moved["Town05/routes_town05_long_w7_11_28_18_28_35"]
    town01 = moved["routes_town01_short_w2_11_16_08_27_10"]
    name01 = town01.split("/")[1]
    (tmp_path / "dataset_index.txt").write_text(
        f"{town05}/ 50\n./{town05}/ 50\n{town05.replace('/', '//')} 50\n"
        f"Town05/../{town05}/ 50\n{town05.split('/')[1]}/ 50\n"
        f"{name01}/ 60\n./{name01}/ 60\n{town01}/ 60\n"
    )
    source = CarlaSource()
    ids = [c.clip_id for c in source.scan(tmp_path, CarlaOptions())]
    assert ids == [town01, town05]  # once each, at the real path
    assert source.notes()[0].startswith("1 routes listed in dataset_index.txt were found by")


def test_index_not_utf8_is_an_annotation_error(tmp_path: Path) -> None:
    make_release(tmp_path)
    index = tmp_path / "dataset_index.txt"
    index.write_bytes("routes_town01_short_w2_11_16_08_27_10/ 60\n".encode("utf-16"))
    with pytest.raises(AnnotationError) as info:
        list(CarlaSource().scan(tmp_path, CarlaOptions()))
    message = str(info.value)
    assert message.startswith(f"{index}: cannot be read (UnicodeDecodeError: ")
    assert message.endswith(
        "expected UTF-8 text with one '<route_dir>/ <num_frames>' per line. Fix: re-save it as "
        "UTF-8 (or make it readable), or delete dataset_index.txt to discover the route folders "
        "instead."
    )


def test_unreadable_index_and_folders(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    write_hand_tree(tmp_path)
    index = tmp_path / "dataset_index.txt"
    read_text = Path.read_text

    def no_index(self: Path, *args: object, **kwargs: object) -> str:
        if self == index:
            raise PermissionError(13, "Permission denied", str(self))
        return read_text(self, *args, **kwargs)

    with monkeypatch.context() as m:
        m.setattr(Path, "read_text", no_index)
        with pytest.raises(AnnotationError, match=r"cannot be read \(PermissionError: "):
            list(CarlaSource().scan(tmp_path, CarlaOptions()))

    listdir, scandir = os.listdir, os.scandir
    denied = {tmp_path / H2 / "measurements", tmp_path / H1}

    def guard(real):
        def call(path=".", *args):
            if Path(path) in denied:
                raise PermissionError(13, "Permission denied", str(path))
            return real(path, *args)

        return call

    monkeypatch.setattr(os, "listdir", guard(listdir))
    monkeypatch.setattr(os, "scandir", guard(scandir))
    clips = scan(tmp_path)
    h1, h2 = clips[H1], clips[H2]
    assert h1.task is None and [(r.reason, r.record) for r in h1.rejects] == [
        ("bad_measurements", f) for f in (4, 14, 24)
    ]
    assert h1.rejects[0].detail.startswith(f"{H1}/: route folder unreadable (PermissionError: ")
    assert h1.rejects[0].detail.endswith(
        "(listed in dataset_index.txt line 1). Fix: make it readable"
    )
    assert h2.task is None and [(r.reason, r.record, r.input) for r in h2.rejects] == [
        ("bad_measurements", 4, f"{H2}/measurements"),
        ("bad_measurements", 14, f"{H2}/measurements"),
    ]
    assert h2.rejects[0].detail.startswith(
        f"{H2}/measurements/: unreadable folder (PermissionError: "
    )


def test_measurements_not_utf8_is_bad_measurements(tmp_path: Path) -> None:
    write_hand_tree(tmp_path)
    (tmp_path / H2 / "measurements" / "0019.json").write_bytes(b'{"gps_x": "\xff"}')
    (tmp_path / H1 / "measurements_all.json").write_bytes(b"[\xfe]")
    clips = scan(tmp_path)
    h1 = clips[H1]
    assert h1.task is None and [(r.reason, r.record) for r in h1.rejects] == [
        ("bad_measurements", f) for f in (4, 14, 24)
    ]
    assert h1.rejects[0].detail.startswith(
        f"{H1}/measurements_all.json: unreadable JSON (UnicodeDecodeError: "
    )
    (r4, r14) = clips[H2].rejects  # frame 19 = the 3rd waypoint of f = 4
    assert (r4.reason, r4.record, r14.record) == ("bad_measurements", 4, 14)
    assert r4.detail.startswith(f"{H2}/measurements/0019.json: unreadable JSON (UnicodeDecodeError")


# --- images: rgb_front per frame, else rgb_full's front view ---------------------------------

P1 = "routes_town06_short_w8_07_07_07_07_07"  # rgb_front 0..12, rgb_full all but 22
P2 = "routes_town07_short_w9_08_08_08_08_08"  # rgb_full only, no 0012
P3 = "routes_town05_short_w1_09_09_09_09_09"  # rgb_front only, no 0030


def write_image_tree(raw: Path) -> None:
    frames = [
        {
            "gps_x": 0.5 * i,
            "gps_y": 0.0,
            "theta": 0.0,
            "speed": 5.0,
            "far_node_x": 0.5 * i + 20,
            "far_node_y": 1.0,
        }
        for i in range(50)
    ]
    for route, front, full in (
        (P1, range(13), [i for i in range(50) if i != 22]),
        (P2, (), [i for i in range(50) if i != 12]),
        (P3, [i for i in range(50) if i != 30], ()),
    ):
        (raw / route).mkdir(parents=True)
        (raw / route / "measurements_all.json").write_text(json.dumps(frames))
        for folder, present in (("rgb_front", front), ("rgb_full", full)):
            if present:
                (raw / route / folder).mkdir()
            for i in present:
                (raw / route / folder / f"{i:04d}.jpg").write_bytes(b"%s %d" % (folder.encode(), i))
    (raw / "dataset_index.txt").write_text(f"{P1}/ 50\n{P2}/ 50\n{P3}/ 50\n")


def test_images_chosen_per_frame(tmp_path: Path) -> None:
    write_image_tree(tmp_path)
    clips = scan(tmp_path)  # grid 4 14 24 34 44; horizon needs f <= 24
    p1 = clips[P1]
    assert [(s.record, s.meta["image_folder"]) for s in p1.task.samples] == [
        (4, "rgb_front"),
        (14, "rgb_full"),  # frames 10-12 from rgb_front, 13-14 from rgb_full
        (24, "rgb_full"),  # 22 in neither listing: the executor rejects it (missing_frame)
    ]
    front, crop = (None, "rgb_front"), ((0.0, 0.0, 1.0, 0.25), "rgb_full")
    want = [(i, *(front if i <= 12 else crop)) for i in (0, 1, 2, 3, 4, 10, 11, 12, 13, 14)]
    want += [(i, *(front if i == 22 else crop)) for i in range(20, 25)]  # rgb_front/ exists
    assert [(f.index, f.crop, f.path) for f in p1.task.files] == [
        (i, c, f"{P1}/{folder}/{i:04d}.jpg") for i, c, folder in want
    ]
    assert p1.task.est_bytes == 100_000 * 15
    assert p1.rejects == []

    p2 = clips[P2]  # rgb_full only: the missing 0012 is looked for there, cropped
    assert [(s.record, s.meta["image_folder"]) for s in p2.task.samples] == [
        (4, "rgb_full"),
        (14, "rgb_full"),
        (24, "rgb_full"),
    ]
    assert {f.crop for f in p2.task.files} == {(0.0, 0.0, 1.0, 0.25)}
    assert [f.path for f in p2.task.files if f.index == 12] == [f"{P2}/rgb_full/0012.jpg"]
    assert p2.rejects == []

    p3 = clips[P3]  # rgb_front only
    assert [s.meta["image_folder"] for s in p3.task.samples] == ["rgb_front"] * 3
    assert p3.rejects == []
    (tmp_path / P3 / "rgb_front" / "0021.jpg").unlink()
    again = scan(tmp_path)[P3]
    assert again.rejects == [] and again.task == p3.task  # file presence is not in the plan

    # a route with neither image folder: frames are looked for in rgb_front/
    shutil.rmtree(tmp_path / P3 / "rgb_front")
    bare = scan(tmp_path)[P3]
    assert [f.path for f in bare.task.files][:1] == [f"{P3}/rgb_front/0000.jpg"]
    assert {f.crop for f in bare.task.files} == {None}
    assert [s.meta["image_folder"] for s in bare.task.samples] == ["rgb_front"] * 3


def test_missing_image_rejected_at_execution(tmp_path: Path) -> None:
    """The executor names the file the plan chose: rgb_front/ when it exists, else rgb_full/."""
    from wisead_data.build.execute import ExecContext, run_file_clip
    from wisead_data.frames import encode_jpeg

    write_image_tree(tmp_path)
    view = np.full((48, 64, 3), 128, np.uint8)
    for path in tmp_path.rglob("*.jpg"):  # valid JPEGs (rgb_full: 4 views stacked)
        full = path.parent.name == "rgb_full"
        path.write_bytes(encode_jpeg(np.concatenate([view] * 4) if full else view, 90).data)
    clips = scan(tmp_path)
    ctx = ExecContext("carla", tmp_path, tmp_path / "out", plan_hash="x")
    for clip_id, frame, sample, folder in (
        (P1, 22, 24, "rgb_front"),
        (P2, 12, 14, "rgb_full"),
    ):
        out = run_file_clip(clips[clip_id].task, ctx)
        (r,) = out.rejects
        assert (r.reason, r.record, r.sample_id, r.detail) == (
            "missing_frame",
            sample,
            f"carla/{clip_id}/{sample:04d}",
            f"{clip_id}/{folder}/{frame:04d}.jpg: file missing",
        )
        assert len(out.samples) == 2
