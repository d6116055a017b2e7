"""Course loading, validation (one test per error kind) and the geometry helpers."""

import copy
import math
import tomllib
from importlib import resources

import numpy as np
import pytest

from services.courses import load_course, shipped_courses
from shared import course as geo
from shared.course import Course


@pytest.fixture(scope="module")
def default_dict():
    return tomllib.loads(resources.files("services.courses").joinpath("default.toml").read_text())


def edited(data, **changes):
    data = copy.deepcopy(data)
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    return data


# ---------------------------------------------------------------- geometry helpers


def _reference_clearance(course, poses, height, within=None):
    """The footprint clearance from the vectorised numpy helpers, every edge and polygon examined."""
    polys = course.footprint(poses)
    walls = [(w.points[:-1], w.points[1:], 0.5 * w.thickness) for w in course.walls]
    polygons = list(course.low) + (list(course.overhead) if height == "high" else [])
    edges = walls + [(p, np.roll(p, -1, axis=0), 0.0) for p in polygons]
    a, b = polys[:, :, None, :], np.roll(polys, -1, axis=1)[:, :, None, :]
    gap = np.full(len(polys), np.inf)
    for starts, ends, radius in edges:
        gap = np.minimum(gap, (geo.segment_distance(a, b, starts, ends) - radius).min(axis=(1, 2)))
    gap = np.maximum(gap, 0.0) if within is None else np.minimum(np.maximum(gap, 0.0), within)
    vertices = np.vstack([w.points for w in course.walls] + polygons)
    overlap = np.any(geo.points_in_polygon(vertices[None, :, :], polys[:, None, :, :]), axis=1)
    for polygon in polygons:
        overlap |= np.any(geo.points_in_polygon(polys, polygon), axis=1)
    return np.where(overlap, 0.0, gap)


@pytest.mark.parametrize("name", shipped_courses())
def test_the_compiled_footprint_clearance_is_the_numpy_helpers(name):
    course = load_course(name)
    xmin, ymin, xmax, ymax = course.bounds
    rng = np.random.default_rng(3)
    poses = np.column_stack([rng.uniform(xmin, xmax, 400), rng.uniform(ymin, ymax, 400), rng.uniform(-np.pi, np.pi, 400)])
    for height in ("high", "low"):
        expected = _reference_clearance(course, poses, height)
        assert np.any(expected == 0.0) and np.any(expected > 0.1)  # both overlaps and open floor are checked
        np.testing.assert_allclose(course.clearance(poses, height), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(course.clearance(poses, height, within=0.05),
                                   _reference_clearance(course, poses, height, within=0.05), rtol=0, atol=1e-12)
    assert course.clearance(poses[:6].reshape(2, 3, 3), "low").shape == (2, 3)


def test_points_in_polygon_handles_concave_shapes():
    l_shape = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    points = np.array([[0.5, 0.5], [1.5, 0.5], [0.5, 1.5], [1.5, 1.5], [3.0, 0.5]])
    assert geo.points_in_polygon(points, l_shape).tolist() == [True, True, True, False, False]


def test_segment_distances():
    assert geo.point_segment_distance([0.5, 1.0], [0, 0], [1, 0]) == pytest.approx(1.0)
    assert geo.point_segment_distance([2.0, 0.0], [0, 0], [1, 0]) == pytest.approx(1.0)
    assert geo.segment_distance([0, -1], [0, 1], [-1, 0], [1, 0]) == 0.0  # crossing
    assert geo.segment_distance([0, 0], [1, 0], [0, 0.5], [1, 0.5]) == pytest.approx(0.5)  # parallel
    assert geo.segment_distance([0, 0], [1, 0], [2, 0], [3, 0]) == pytest.approx(1.0)  # collinear, apart


def test_triangulate_preserves_area():
    l_shape = np.array([[0, 0], [2, 0], [2, 1], [1, 1], [1, 2], [0, 2]], dtype=float)
    triangles = geo.triangulate(l_shape)
    assert len(triangles) == 4
    assert sum(abs(geo.polygon_area(t)) for t in triangles) == pytest.approx(3.0)


def test_footprint_and_clearance():
    course = load_course("default")
    corners = geo.footprint([0.0, 0.0, math.pi / 2], 0.36, 0.33)
    np.testing.assert_allclose(np.sort(corners[:, 1]), [-0.18, -0.18, 0.18, 0.18], atol=1e-12)
    # Centred in corridor A (inner wall faces at y = 0.025 and 0.925): 0.45 - 0.165 - ... = 0.285 m each side.
    assert course.clearance([1.2, 0.475, 0.0], "low") == pytest.approx(0.285)
    assert course.clearance([1.2, 0.475, 0.0], "high") == 0.0  # under the pipe rack
    assert course.clearance([0.4, 0.475, 0.0], "high") == pytest.approx(0.195)  # nose wall at x = 0.025
    assert course.overhead_clearance([0.5, 0.475, 0.0]) == pytest.approx(1.0 - 0.68)
    assert course.clearance(np.zeros((2, 5, 3)) + [0.4, 0.475, 0.0], "low").shape == (2, 5)


# ---------------------------------------------------------------- shipped courses


@pytest.mark.parametrize("name", ["default", "mirrored", "long"])
def test_shipped_courses_have_the_inspection_features(name):
    course = load_course(name)
    assert name in shipped_courses()
    assert course.overhead and course.low
    route = course.route_points
    length = float(np.sum(np.linalg.norm(np.diff(route, axis=0), axis=1)))
    assert 4.0 <= length <= 8.0
    headings = np.arctan2(*np.diff(route, axis=0).T[::-1])
    assert np.sum(np.abs(np.diff(np.unwrap(headings))) > math.radians(30)) >= 2  # at least two turns
    assert {w.height for w in course.route} == {"high", "low"}


def test_load_by_path_and_unknown_name(tmp_path, default_dict):
    path = tmp_path / "copy.toml"
    path.write_text(resources.files("services.courses").joinpath("default.toml").read_text())
    assert load_course(path).name == "default"
    with pytest.raises(ValueError, match="unknown course"):
        load_course("no_such_course")
    with pytest.raises(ValueError, match="does not exist"):
        load_course(tmp_path / "missing.toml")
    (tmp_path / "broken.toml").write_text("walls = [")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_course(tmp_path / "broken.toml")


# ---------------------------------------------------------------- validation errors


def test_missing_field(default_dict):
    with pytest.raises(ValueError, match="missing the required field 'start'"):
        Course.from_dict(edited(default_dict, start=None))


def test_mistyped_field(default_dict):
    data = copy.deepcopy(default_dict)
    data["walls"][0]["thickness"] = "thick"
    with pytest.raises(ValueError, match=r"walls\[0\]\.thickness must be a finite number"):
        Course.from_dict(data)
    data = edited(default_dict, start={"x": [0.3], "y": [0.4, 0.55], "heading": [-0.1, 0.1]})
    with pytest.raises(ValueError, match=r"start\.x must be a \[low, high\] pair"):
        Course.from_dict(data)


def test_degenerate_polygon(default_dict):
    data = edited(default_dict, low=[{"polygon": [[2.9, 1.8], [3.1, 1.8], [3.4, 1.8]]}])
    with pytest.raises(ValueError, match=r"low\[0\]\.polygon is degenerate: its area is zero"):
        Course.from_dict(data)


def test_self_intersecting_polygon(default_dict):
    bow_tie = [[2.9, 1.8], [3.4, 2.3], [3.4, 1.8], [2.9, 2.3]]
    with pytest.raises(ValueError, match=r"overhead\[0\]\.polygon is self-intersecting"):
        Course.from_dict(edited(default_dict, overhead=[{"polygon": bow_tie}]))


def test_start_region_overlapping_an_obstacle(default_dict):
    data = edited(default_dict, low=[{"polygon": [[0.5, 0.3], [0.7, 0.3], [0.7, 0.6], [0.5, 0.6]]}])
    with pytest.raises(ValueError, match="start region comes within"):
        Course.from_dict(data)


def test_goal_unreachable(default_dict):
    # A low obstacle across corridor B leaves only 5 cm gaps: no way to the hall, overhead or not.
    data = edited(default_dict, low=[{"polygon": [[1.7, 1.2], [2.55, 1.2], [2.55, 1.4], [1.7, 1.4]]}])
    with pytest.raises(ValueError, match="goal region is unreachable"):
        Course.from_dict(data)
    # The same block as an overhead obstacle is passable in the low gait.
    passable = edited(default_dict, overhead=default_dict["overhead"] + data["low"])
    assert len(Course.from_dict(passable).overhead) == 2


def test_start_and_goal_overlapping(default_dict):
    data = edited(default_dict, goal={"box": {"x": [0.4, 0.7], "y": [0.3, 0.6]}})
    with pytest.raises(ValueError, match="start region overlaps the goal region"):
        Course.from_dict(data)


def test_route_must_end_in_goal(default_dict):
    data = copy.deepcopy(default_dict)
    data["route"][-1]["point"] = [3.0, 2.7]
    with pytest.raises(ValueError, match="route must end inside the goal region"):
        Course.from_dict(data)
    data["route"][-1] = {"point": [3.975, 2.1], "height": "medium"}
    with pytest.raises(ValueError, match=r"route\[7\]\.height must be one of"):
        Course.from_dict(data)


# ---------------------------------------------------------------- occluded regions


def test_occluded_regions_are_optional_polygons(default_dict):
    assert load_course("default").occluded == ()
    blind_spots = [{"polygon": [[0.6, 0.0], [0.85, 0.0], [0.85, 0.95]]},
                   {"polygon": [[2.0, 1.0], [2.4, 1.0], [2.4, 1.5], [2.0, 1.5]]}]
    course = Course.from_dict(edited(default_dict, occluded=blind_spots))
    assert len(course.occluded) == 2 and course.occluded[1].shape == (4, 2)
    np.testing.assert_array_equal(course.occluded[0], blind_spots[0]["polygon"])
    assert len(course.low) == 1 and len(course.overhead) == 1  # they stop nothing: not obstacles


@pytest.mark.parametrize("occluded, message", [
    ({"polygon": [[0, 0], [1, 0], [1, 1]]}, r"course field 'occluded' must be a list of tables \(\[\[occluded\]\] in TOML\)"),
    ([{"points": [[0, 0], [1, 0], [1, 1]]}], r"occluded\[0\] is missing the required field 'polygon'"),
    ([{"polygon": [[0, 0], [1, 0]]}], r"occluded\[0\]\.polygon must be a list of at least 3 \[x, y\] points"),
    ([{"polygon": [[0, 0], [1, 0], [1, "up"]]}], r"occluded\[0\]\.polygon\[2\]\[1\] must be a finite number"),
    ([{"polygon": [[2.9, 1.8], [3.4, 2.3], [3.4, 1.8], [2.9, 2.3]]}], r"occluded\[0\]\.polygon is self-intersecting"),
    ([{"polygon": [[0, 0], [1, 0], [1, 1]]}, {"polygon": [[0, 0], [1, 0], [2, 0]]}],
     r"occluded\[1\]\.polygon is degenerate: its area is zero"),
])
def test_bad_occluded_regions_are_refused_by_name(default_dict, occluded, message):
    with pytest.raises(ValueError, match=message):
        Course.from_dict(edited(default_dict, occluded=occluded))


@pytest.mark.parametrize("name", shipped_courses())
def test_a_course_travels_as_its_dict_and_comes_back_the_same(name):
    course = load_course(name)
    again = Course.from_dict(course.to_dict())
    assert again.to_dict() == course.to_dict()
    poses = np.random.default_rng(0).uniform([-0.5, -3.5, -math.pi], [4.5, 3.5, math.pi], (300, 3))
    for height in ("high", "low"):
        assert np.array_equal(again.clearance(poses, height), course.clearance(poses, height))
    assert np.array_equal(again.in_goal(poses[:, :2]), course.in_goal(poses[:, :2]))
