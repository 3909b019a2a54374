"""waypoints.py: ego-frame transform, one-decimal text, strict parsing (SOURCES.md section 3)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wisead_data.errors import WaypointParseError
from wisead_data.waypoints import (
    format_point,
    format_waypoints,
    lmdrive_local,
    parse_waypoints,
    round_waypoints,
    to_ego,
)

ANSWER = "The next five passing waypoints are {}."


def heading_vectors(theta: float) -> tuple[np.ndarray, np.ndarray]:
    """(forward, right) unit vectors in the gps (north, east) plane for compass theta."""
    return np.array([math.cos(theta), math.sin(theta)]), np.array(
        [-math.sin(theta), math.cos(theta)]
    )


def place(ego: np.ndarray, theta: float, rel: np.ndarray) -> np.ndarray:
    """gps points of relative motions rel (k, 2) = (right, forward) metres from the ego."""
    fwd, right = heading_vectors(theta)
    return ego + rel[:, :1] * right + rel[:, 1:] * fwd


# --- worked example ------------------------------------------------------------------------


@pytest.mark.parametrize("degrees", [0, 90, 180, 270, 37, -90])
def test_worked_example_five_ahead_two_right(degrees: float) -> None:
    theta = math.radians(degrees)
    ego = np.array([-120.37, 88.12])
    point = place(ego, theta, np.array([[2.0, 5.0]]))
    local = lmdrive_local(point, ego, theta)[0]
    assert local == pytest.approx([2.0, -5.0], abs=1e-9)  # LMDrive: y = -forward
    assert to_ego(point, ego, theta)[0] == pytest.approx([2.0, 5.0], abs=1e-9)
    assert format_point(to_ego(point, ego, theta)[0]) == "(2.0, 5.0)"


def test_heading_conventions_by_hand() -> None:
    # Facing north (theta 0): east is right.  Facing east (pi/2): south is right.
    ego = np.zeros(2)
    assert to_ego([[0.0, 3.0]], ego, 0.0)[0] == pytest.approx([3.0, 0.0], abs=1e-12)
    assert to_ego([[10.0, 0.0]], ego, 0.0)[0] == pytest.approx([0.0, 10.0], abs=1e-12)
    assert to_ego([[-3.0, 0.0]], ego, math.pi / 2)[0] == pytest.approx([3.0, 0.0], abs=1e-12)
    assert to_ego([[0.0, 10.0]], ego, math.pi / 2)[0] == pytest.approx([0.0, 10.0], abs=1e-12)


def test_right_turn_gives_positive_x() -> None:
    # Constant speed 6 m/s, yaw rate +0.3 rad/s (clockwise = right), sampled at 0.5 s.
    theta0, v, w = math.radians(123.0), 6.0, 0.3
    ego = np.array([50.0, -20.0])
    ts = np.arange(1, 6) * 0.5
    th = theta0 + w * ts
    north = ego[0] + v / w * (np.sin(th) - math.sin(theta0))
    east = ego[1] - v / w * (np.cos(th) - math.cos(theta0))
    wp = round_waypoints(to_ego(np.stack([north, east], 1), ego, theta0))
    assert (wp[1:, 0] > 0).all() and (np.diff(wp[:, 0]) > 0).all()
    assert (wp[:, 1] > 0).all()  # still ahead


# --- rounding and formatting ---------------------------------------------------------------


def test_numpy_rounding_and_negative_zero() -> None:
    assert format_point((0.15, 0.25)) == "(0.2, 0.2)"  # numpy half-to-even on v*10
    assert f"{0.15:.1f}" == "0.1"  # what bare formatting would have written
    assert format_point((-0.04, -0.0)) == "(0.0, 0.0)"
    out = round_waypoints(np.array([-0.04, -0.0, 0.0 * -1]))
    assert not np.signbit(out).any()
    assert format_waypoints([[1, 2], [-3.25, 4.96]]) == "(1.0, 2.0), (-3.2, 5.0)"


def test_format_rejects_bad_shapes() -> None:
    with pytest.raises(ValueError):
        format_point([[1.0, 2.0], [3.0, 4.0]])
    with pytest.raises(ValueError):
        format_waypoints([1.0, 2.0, 3.0])


finite = st.floats(min_value=-500, max_value=500, allow_nan=False, allow_infinity=False)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=5, max_size=5))
def test_format_parse_round_trip(points: list[tuple[float, float]]) -> None:
    arr = np.array(points)
    text = format_waypoints(arr)
    expected = round_waypoints(arr)
    np.testing.assert_array_equal(parse_waypoints(text), expected)
    np.testing.assert_array_equal(parse_waypoints(ANSWER.format(text)), expected)
    assert format_waypoints(parse_waypoints(text)) == text  # the text is a fixed point


@settings(max_examples=50, deadline=None)
@given(st.integers(1, 9), st.lists(st.tuples(finite, finite), min_size=1, max_size=9))
def test_round_trip_other_counts(n: int, points: list[tuple[float, float]]) -> None:
    arr = np.array(points)
    text = format_waypoints(arr)
    if len(points) == n:
        assert parse_waypoints(text, n=n).shape == (n, 2)
    else:
        with pytest.raises(WaypointParseError, match=f"expected {n} .*found {len(points)}"):
            parse_waypoints(text, n=n)


# Relative motions on a centimetre grid that keeps 1 cm away from the rounding ties (x.x5), so
# float noise of the rotation can never flip a digit.
centimetres = st.integers(-5000, 5000).filter(lambda c: c % 10 != 5)
rel_motion = st.lists(st.tuples(centimetres, centimetres), min_size=5, max_size=5)


@settings(max_examples=200, deadline=None)
@given(
    rel_motion,
    st.tuples(centimetres, centimetres),
    st.floats(0, 2 * math.pi),
    st.floats(0, 2 * math.pi),
    st.tuples(st.floats(-2000, 2000), st.floats(-2000, 2000)),
)
def test_rotation_invariance(
    rel: list[tuple[int, int]],
    target: tuple[int, int],
    theta_a: float,
    theta_b: float,
    ego: tuple[float, float],
) -> None:
    ego_a = np.array(ego)
    ego_b = ego_a + np.array([37.5, -12.25])
    rel_m = np.array(rel, dtype=float) / 100.0
    target_m = np.array([target], dtype=float) / 100.0
    texts = []
    for e, th in ((ego_a, theta_a), (ego_b, theta_b)):
        wp = to_ego(place(e, th, rel_m), e, th)
        tp = to_ego(place(e, th, target_m), e, th)
        texts.append((format_point(tp[0]), format_waypoints(wp)))
        np.testing.assert_allclose(wp, rel_m, atol=1e-6)
    assert texts[0] == texts[1]
    decimetres = [(round(x / 10), round(y / 10)) for x, y in rel]  # no ties: c % 10 != 5
    assert texts[0][1] == ", ".join(f"({x / 10:.1f}, {y / 10:.1f})" for x, y in decimetres)


def test_nan_propagates_for_callers_to_reject() -> None:
    out = to_ego([[1.0, 2.0]], [0.0, 0.0], float("nan"))
    assert not np.isfinite(out).any()


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize(
    ("points", "ego", "theta"),
    [
        ([[1.0, 2.0]], [0.0, 0.0], NAN),  # NaN compass: LMDrive's first frames
        ([[1.0, 2.0]] * 5, [0.0, 0.0], NAN),
        ([[1.0, 2.0]] * 5, [0.0, 0.0], INF),  # cos(inf): "invalid value encountered in cos"
        ([[INF, 1.0]] * 5, [0.0, 0.0], 0.3),  # "invalid value encountered in matmul"
        ([[INF, 1.0]], [INF, 0.0], 0.3),  # inf - inf
        ([[NAN, 1.0]] * 5, [NAN, 0.0], NAN),
    ],
)
def test_non_finite_poses_are_quiet(points: list, ego: list, theta: float) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a RuntimeWarning would fail here (and under pytest)
        out = to_ego(points, ego, theta)
        local = lmdrive_local(points, ego, theta)
    assert out.shape == local.shape == (len(points), 2)
    assert not np.isfinite(out).all() and not np.isfinite(local).all()


# --- strict parsing ------------------------------------------------------------------------

FIVE = "(0.0, 3.0), (0.1, 6.1), (0.1, 9.1), (0.2, 12.2), (0.3, 15.2)"


def test_parse_the_answer_sentence_and_bare_pairs() -> None:
    expected = np.array([[0.0, 3.0], [0.1, 6.1], [0.1, 9.1], [0.2, 12.2], [0.3, 15.2]])
    np.testing.assert_array_equal(parse_waypoints(ANSWER.format(FIVE)), expected)
    np.testing.assert_array_equal(parse_waypoints(FIVE), expected)
    spaced = "( -1 ,2 ),(3.5,  -4.25), (0,0) ,(+1.0, 1.0)   (7, 8)"
    np.testing.assert_array_equal(
        parse_waypoints(spaced), [[-1, 2], [3.5, -4.25], [0, 0], [1, 1], [7, 8]]
    )
    assert parse_waypoints("(1.0, 2.0)", n=1).shape == (1, 2)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("", "expected 5 .*found 0"),
        ("(0.0, 3.0), (0.1, 6.1), (0.1, 9.1), (0.2, 12.2)", "expected 5 .*found 4"),
        (FIVE + ", (0.4, 18.0)", "expected 5 .*found 6"),
        ("The next five passing waypoints are nan.", "found 0"),
        (FIVE.replace("(0.1, 6.1)", "(nan, 6.1)"), "not two numbers"),
        (FIVE.replace("(0.1, 6.1)", "(0.1, inf)"), "not two numbers"),
        (FIVE.replace("(0.1, 6.1)", "(0.1, abc)"), "not two numbers"),
        (FIVE.replace("(0.1, 6.1)", "(0.1, 6.1, 2.0)"), "not two numbers"),
        (FIVE.replace("(0.1, 6.1)", "(1e3, 6.1)"), "not two numbers"),
        ("(" + "9" * 400 + ", 1.0)" + ", (1, 1)" * 4, "non-finite"),
    ],
)
def test_parse_errors_are_named(text: str, match: str) -> None:
    with pytest.raises(WaypointParseError, match=match) as info:
        parse_waypoints(text)
    assert isinstance(info.value, ValueError)
    assert "Fix:" in str(info.value)
    assert repr(text[:80])[:30] in str(info.value)


def test_parse_rejects_non_string() -> None:
    with pytest.raises(WaypointParseError, match="string"):
        parse_waypoints(None)  # type: ignore[arg-type]
