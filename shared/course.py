"""The inspection course (paper §5.1): walls, overhead and low obstacles, start and goal regions, route, and
where the motion capture cannot see the robot.

    from shared.course import Course
    course = Course.from_toml(text)                   # services.courses.load_course reads the files
    course.clearance(poses, "low")                    # metres between robot footprints and what they hit
    course.in_goal(points), course.start.sample(rng)

Coordinates are metres in the ground frame. Walls are polylines with a thickness and stop both gaits;
low obstacles (polygons) stop both gaits; overhead obstacles (polygons) stop only the high gait, the low
gait walks under them. The route (waypoints with the gait height expected on the leg that ends at each)
is for the scripted expert and the figures only; the imitation models never see it. Occluded regions
(polygons) stop nothing: while the robot's centre is inside one, the motion capture has no measurement.

A course file is TOML::

    name = "default"
    description = "..."
    [[walls]]                    # one table per polyline
    thickness = 0.05
    points = [[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]]
    closed = false               # optional: join the last point to the first
    [[overhead]]                 # also [[low]]
    polygon = [[...], [...], [...]]
    [[occluded]]                 # optional: the motion capture loses the robot's centre inside it
    polygon = [[...], [...], [...]]
    [start]                      # box of start positions and a heading range (radians)
    x = [0.25, 0.45]
    y = [0.40, 0.55]
    heading = [-0.1, 0.1]
    [goal]                       # either box = {x = [..], y = [..]} or polygon = [[..], ...]
    box = {x = [3.4, 3.95], y = [1.8, 2.4]}
    [[route]]                    # first waypoint: where the route starts
    point = [0.35, 0.475]
    height = "high"

``Course.from_dict`` validates everything and raises ValueError naming the field and what was expected. Reading
course files (a path, or a course shipped with mimic) is the services' side: ``services.courses``.
The geometry helpers at the top of this module are vectorised numpy, the footprint clearance their compiled (numba)
form, and they are shared by the sim, the expert and the policy's step guard.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass

import numba
import numpy as np
from scipy import ndimage

from shared.gait import HEIGHTS, GaitParams

# --------------------------------------------------------------------------------------------------
# Geometry helpers (vectorised; points are (..., 2) arrays)
# --------------------------------------------------------------------------------------------------


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def polygon_area(polygon) -> float:
    """Signed area of a polygon (k, 2): positive when its vertices run counter-clockwise."""
    poly = np.asarray(polygon, dtype=float)
    return 0.5 * float(np.sum(_cross(poly, np.roll(poly, -1, axis=0))))


def point_segment_distance(points, a, b) -> np.ndarray:
    """Distance from points to segments a–b; all arguments broadcast over their leading axes."""
    points, a, b = (np.asarray(v, dtype=float) for v in (points, a, b))
    ab = b - a
    length_sq = np.sum(ab * ab, axis=-1)
    t = np.sum((points - a) * ab, axis=-1) / np.where(length_sq > 0, length_sq, 1.0)
    closest = a + np.clip(t, 0.0, 1.0)[..., None] * ab
    return np.linalg.norm(points - closest, axis=-1)


def segment_distance(p1, p2, q1, q2) -> np.ndarray:
    """Distance between segments p1–p2 and q1–q2 (0 where they cross), broadcasting."""
    p1, p2, q1, q2 = (np.asarray(v, dtype=float) for v in (p1, p2, q1, q2))
    d1 = _cross(q2 - q1, p1 - q1)
    d2 = _cross(q2 - q1, p2 - q1)
    d3 = _cross(p2 - p1, q1 - p1)
    d4 = _cross(p2 - p1, q2 - p1)
    proper_crossing = (d1 * d2 < 0) & (d3 * d4 < 0)
    endpoint_distance = np.minimum(
        np.minimum(point_segment_distance(p1, q1, q2), point_segment_distance(p2, q1, q2)),
        np.minimum(point_segment_distance(q1, p1, p2), point_segment_distance(q2, p1, p2)),
    )
    return np.where(proper_crossing, 0.0, endpoint_distance)


def points_in_polygon(points, polygon) -> np.ndarray:
    """Even-odd test of points (..., 2) against a polygon (..., k, 2); leading axes broadcast."""
    pts = np.asarray(points, dtype=float)[..., None, :]
    a = np.asarray(polygon, dtype=float)
    b = np.roll(a, -1, axis=-2)
    px, py = pts[..., 0], pts[..., 1]
    ax, ay, bx, by = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    straddles = (ay > py) != (by > py)
    dy = np.where(straddles, by - ay, 1.0)
    x_cross = ax + (py - ay) * (bx - ax) / dy
    return np.sum(straddles & (px < x_cross), axis=-1) % 2 == 1


def footprint(poses, length: float, width: float) -> np.ndarray:
    """Corners (..., 4, 2), counter-clockwise, of the robot's rectangle at poses (..., 3)."""
    poses = np.asarray(poses, dtype=float)
    local = 0.5 * np.array([[length, -width], [length, width], [-length, width], [-length, -width]])
    cos_t, sin_t = np.cos(poses[..., 2])[..., None], np.sin(poses[..., 2])[..., None]
    x = poses[..., 0][..., None] + local[:, 0] * cos_t - local[:, 1] * sin_t
    y = poses[..., 1][..., None] + local[:, 0] * sin_t + local[:, 1] * cos_t
    return np.stack([x, y], axis=-1)


@numba.njit(cache=True)
def _point_segment_gap(px, py, ax, ay, bx, by) -> float:
    """``point_segment_distance`` for one point and one segment."""
    abx, aby = bx - ax, by - ay
    length_sq = abx * abx + aby * aby
    t = ((px - ax) * abx + (py - ay) * aby) / (length_sq if length_sq > 0 else 1.0)
    t = min(max(t, 0.0), 1.0)
    dx, dy = px - (ax + t * abx), py - (ay + t * aby)
    return math.sqrt(dx * dx + dy * dy)


@numba.njit(cache=True)
def _segment_gap(p1x, p1y, p2x, p2y, q1x, q1y, q2x, q2y) -> float:
    """``segment_distance`` for one pair of segments."""
    d1 = (q2x - q1x) * (p1y - q1y) - (q2y - q1y) * (p1x - q1x)
    d2 = (q2x - q1x) * (p2y - q1y) - (q2y - q1y) * (p2x - q1x)
    d3 = (p2x - p1x) * (q1y - p1y) - (p2y - p1y) * (q1x - p1x)
    d4 = (p2x - p1x) * (q2y - p1y) - (p2y - p1y) * (q2x - p1x)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return 0.0
    return min(min(_point_segment_gap(p1x, p1y, q1x, q1y, q2x, q2y), _point_segment_gap(p2x, p2y, q1x, q1y, q2x, q2y)),
               min(_point_segment_gap(q1x, q1y, p1x, p1y, p2x, p2y), _point_segment_gap(q2x, q2y, p1x, p1y, p2x, p2y)))


@numba.njit(cache=True)
def _inside(px, py, corners, start, stop) -> bool:
    """``points_in_polygon`` for one point and the polygon ``corners[start:stop]``."""
    crossings = 0
    for i in range(start, stop):
        j = i + 1 if i + 1 < stop else start
        ax, ay, bx, by = corners[i, 0], corners[i, 1], corners[j, 0], corners[j, 1]
        if (ay > py) != (by > py) and px < ax + (py - ay) * (bx - ax) / (by - ay):
            crossings += 1
    return crossings % 2 == 1


@numba.njit(cache=True)
def _overlaps(poly, vertices, corners, offsets) -> bool:
    """Whether ``poly`` (k, 2) overlaps an obstacle: one of the obstacles' vertices inside it, or one of its corners
    inside an obstacle polygon (``corners[offsets[p]:offsets[p + 1]]``)."""
    k = poly.shape[0]
    for v in range(vertices.shape[0]):
        if _inside(vertices[v, 0], vertices[v, 1], poly, 0, k):
            return True
    for p in range(offsets.shape[0] - 1):
        for j in range(k):
            if _inside(poly[j, 0], poly[j, 1], corners, offsets[p], offsets[p + 1]):
                return True
    return False


@numba.njit(cache=True)
def _polygon_gaps(polys, starts, ends, radii, vertices, corners, offsets, within):
    """Per polygon of ``polys`` (n, k, 2): its distance to the edges (minus their radii), at most ``within``, 0 if
    it overlaps an obstacle; the compiled form of the numpy helpers above, one pass per polygon."""
    n, k = polys.shape[0], polys.shape[1]
    out = np.empty(n)
    for i in range(n):
        poly = polys[i]
        if _overlaps(poly, vertices, corners, offsets):
            out[i] = 0.0
            continue
        gap = np.inf
        for j in range(k):
            nxt = j + 1 if j + 1 < k else 0
            for e in range(starts.shape[0]):
                d = _segment_gap(poly[j, 0], poly[j, 1], poly[nxt, 0], poly[nxt, 1],
                                 starts[e, 0], starts[e, 1], ends[e, 0], ends[e, 1]) - radii[e]
                gap = min(gap, d)
        out[i] = min(max(gap, 0.0), within)
    return out


def polygon_self_intersects(polygon) -> bool:
    """True if two non-adjacent edges of the polygon touch or cross."""
    poly = np.asarray(polygon, dtype=float)
    k = len(poly)
    nxt = np.roll(poly, -1, axis=0)
    i, j = np.triu_indices(k, 2)
    keep = ~((i == 0) & (j == k - 1))  # the first and last edges share vertex 0
    i, j = i[keep], j[keep]
    return bool(np.any(segment_distance(poly[i], nxt[i], poly[j], nxt[j]) < 1e-12))


def triangulate(polygon) -> list[np.ndarray]:
    """Split a simple polygon into triangles (ear clipping), for engines that need convex pieces."""
    poly = np.asarray(polygon, dtype=float)
    if polygon_area(poly) < 0:
        poly = poly[::-1]
    remaining = list(range(len(poly)))
    triangles = []
    while len(remaining) > 3:
        for position in range(len(remaining)):
            prev_i, i, next_i = (remaining[position - 1], remaining[position], remaining[(position + 1) % len(remaining)])
            a, b, c = poly[prev_i], poly[i], poly[next_i]
            if _cross(b - a, c - b) <= 1e-15:
                continue  # reflex or flat corner: not an ear
            others = [v for v in remaining if v not in (prev_i, i, next_i)]
            triangle = np.array([a, b, c])
            if others and np.any(points_in_polygon(poly[others], triangle)):
                continue
            triangles.append(triangle)
            remaining.pop(position)
            break
        else:
            raise ValueError("polygon could not be triangulated; expected a simple (non-self-intersecting) polygon")
    triangles.append(poly[remaining])
    return triangles


# --------------------------------------------------------------------------------------------------
# Course parts
# --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Wall:
    """A wall: a polyline of points (n, 2) with a thickness, centred on the polyline."""

    points: np.ndarray
    thickness: float

    @property
    def segments(self) -> np.ndarray:
        """(n-1, 2, 2) array of segment end points."""
        return np.stack([self.points[:-1], self.points[1:]], axis=1)


@dataclass(frozen=True)
class StartRegion:
    """Box of start positions with a range of headings (radians)."""

    x: tuple[float, float]
    y: tuple[float, float]
    heading: tuple[float, float]

    @property
    def polygon(self) -> np.ndarray:
        (x0, x1), (y0, y1) = self.x, self.y
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])

    @property
    def centre(self) -> np.ndarray:
        """Middle pose of the region."""
        return np.array([np.mean(self.x), np.mean(self.y), np.mean(self.heading)])

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        """A start pose drawn uniformly from the region."""
        low = np.array([self.x[0], self.y[0], self.heading[0]])
        high = np.array([self.x[1], self.y[1], self.heading[1]])
        return rng.uniform(low, high)

    def contains(self, pose) -> bool:
        x, y, theta = np.asarray(pose, dtype=float)
        return bool(
            self.x[0] <= x <= self.x[1] and self.y[0] <= y <= self.y[1] and self.heading[0] <= theta <= self.heading[1]
        )


@dataclass(frozen=True)
class Waypoint:
    """A route point; ``height`` is the gait expected on the leg that ends here."""

    x: float
    y: float
    height: str


@dataclass(frozen=True)
class _Obstacles:
    """Everything that stops the robot at one gait height, flattened for vectorised distance queries."""

    edge_start: np.ndarray  # (m, 2)
    edge_end: np.ndarray  # (m, 2)
    edge_radius: np.ndarray  # (m,) half wall thickness, 0 for polygon edges
    vertices: np.ndarray  # (v, 2) wall points and polygon corners
    polygons: tuple[np.ndarray, ...]
    polygon_points: np.ndarray  # (p, 2) the polygons' corners, one after the other
    polygon_offsets: np.ndarray  # (len(polygons) + 1,) where each polygon's corners start in polygon_points


# --------------------------------------------------------------------------------------------------
# Parsing helpers: each names the offending field and what was expected
# --------------------------------------------------------------------------------------------------


def _number(value, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{field} must be a finite number, got {value!r}")
    return float(value)


def _points(value, field: str, minimum: int) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) < minimum:
        raise ValueError(f"{field} must be a list of at least {minimum} [x, y] points, got {value!r}")
    points = []
    for index, point in enumerate(value):
        if not isinstance(point, (list, tuple)) or len(point) != 2:
            raise ValueError(f"{field}[{index}] must be an [x, y] pair, got {point!r}")
        points.append([_number(point[0], f"{field}[{index}][0]"), _number(point[1], f"{field}[{index}][1]")])
    return np.array(points)


def _interval(value, field: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError(f"{field} must be a [low, high] pair, got {value!r}")
    low, high = _number(value[0], f"{field}[0]"), _number(value[1], f"{field}[1]")
    if low > high:
        raise ValueError(f"{field} must have low <= high, got {value!r}")
    return low, high


def _table(data: dict, key: str, where: str) -> dict:
    if key not in data:
        raise ValueError(f"{where} is missing the required field {key!r}")
    value = data[key]
    if not isinstance(value, dict):
        raise ValueError(f"{where}.{key} must be a table, got {type(value).__name__}")
    return value


def _table_list(data: dict, key: str, required: bool) -> list[dict]:
    if key not in data:
        if required:
            raise ValueError(f"course is missing the required field {key!r} (a list of tables)")
        return []
    value = data[key]
    if not isinstance(value, list) or not all(isinstance(item, dict) for item in value):
        raise ValueError(f"course field {key!r} must be a list of tables ([[{key}]] in TOML)")
    return value


def _polygon(value, field: str) -> np.ndarray:
    poly = _points(value, field, minimum=3)
    if np.any(np.all(np.isclose(poly, np.roll(poly, -1, axis=0), atol=1e-9), axis=1)):
        raise ValueError(f"{field} is degenerate: it repeats a vertex; expected distinct consecutive vertices")
    if polygon_self_intersects(poly):
        raise ValueError(f"{field} is self-intersecting; expected a simple polygon whose edges do not cross")
    if abs(polygon_area(poly)) < 1e-9:
        raise ValueError(f"{field} is degenerate: its area is zero; expected a polygon enclosing some area")
    return poly


class Course:
    """A validated inspection course. Build with ``Course.from_toml`` or ``Course.from_dict``."""

    #: grid spacing (m) of the reachability check
    GRID_STEP = 0.025

    def __init__(self, name, description, walls, overhead, low, start, goal, route, gait=GaitParams(), occluded=()):
        self.name: str = name
        self.description: str = description
        self.walls: tuple[Wall, ...] = tuple(walls)
        self.overhead: tuple[np.ndarray, ...] = tuple(overhead)
        self.low: tuple[np.ndarray, ...] = tuple(low)
        self.start: StartRegion = start
        self.goal: np.ndarray = goal
        self.route: tuple[Waypoint, ...] = tuple(route)
        self.gait: GaitParams = gait
        #: polygons where the motion capture does not see the robot (they stop nothing)
        self.occluded: tuple[np.ndarray, ...] = tuple(occluded)
        self._obstacles = {height: self._collect(height) for height in HEIGHTS}
        self._overhead_only = self._collect_polygons(self.overhead) if self.overhead else None
        self._validate_layout()

    # ---------------------------------------------------------------- construction

    @classmethod
    def from_dict(cls, data: dict, gait: GaitParams = GaitParams()) -> "Course":
        """Course from a parsed TOML document; ValueError on any missing, mistyped or inconsistent field."""
        if not isinstance(data, dict):
            raise ValueError(f"course must be a table, got {type(data).__name__}")
        name = data.get("name", "unnamed")
        description = data.get("description", "")
        if not isinstance(name, str) or not isinstance(description, str):
            raise ValueError("course fields 'name' and 'description' must be strings")

        walls = []
        for index, wall in enumerate(_table_list(data, "walls", required=True)):
            field = f"walls[{index}]"
            if "points" not in wall or "thickness" not in wall:
                raise ValueError(f"{field} needs 'points' and 'thickness'")
            points = _points(wall["points"], f"{field}.points", minimum=2)
            thickness = _number(wall["thickness"], f"{field}.thickness")
            if thickness <= 0:
                raise ValueError(f"{field}.thickness must be positive, got {thickness}")
            closed = wall.get("closed", False)
            if not isinstance(closed, bool):
                raise ValueError(f"{field}.closed must be true or false, got {closed!r}")
            if closed:
                points = np.vstack([points, points[:1]])
            if np.any(np.linalg.norm(np.diff(points, axis=0), axis=1) < 1e-9):
                raise ValueError(f"{field}.points is degenerate: it repeats a point; expected distinct consecutive points")
            walls.append(Wall(points=points, thickness=thickness))

        polygons = {}
        for kind in ("overhead", "low", "occluded"):
            polygons[kind] = []
            for index, item in enumerate(_table_list(data, kind, required=False)):
                if "polygon" not in item:
                    raise ValueError(f"{kind}[{index}] is missing the required field 'polygon'")
                polygons[kind].append(_polygon(item["polygon"], f"{kind}[{index}].polygon"))

        start_table = _table(data, "start", "course")
        for key in ("x", "y", "heading"):
            if key not in start_table:
                raise ValueError(f"start is missing the required field {key!r}")
        start = StartRegion(
            x=_interval(start_table["x"], "start.x"),
            y=_interval(start_table["y"], "start.y"),
            heading=_interval(start_table["heading"], "start.heading"),
        )

        goal_table = _table(data, "goal", "course")
        if ("box" in goal_table) == ("polygon" in goal_table):
            raise ValueError("goal needs exactly one of 'box' ({x = [lo, hi], y = [lo, hi]}) or 'polygon'")
        if "box" in goal_table:
            box = _table(goal_table, "box", "goal")
            (x0, x1), (y0, y1) = _interval(box.get("x"), "goal.box.x"), _interval(box.get("y"), "goal.box.y")
            goal = _polygon([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], "goal.box")
        else:
            goal = _polygon(goal_table["polygon"], "goal.polygon")

        route = []
        route_tables = _table_list(data, "route", required=True)
        if len(route_tables) < 2:
            raise ValueError(f"route must have at least 2 waypoints, got {len(route_tables)}")
        for index, item in enumerate(route_tables):
            field = f"route[{index}]"
            if "point" not in item or "height" not in item:
                raise ValueError(f"{field} needs 'point' ([x, y]) and 'height' ('high' or 'low')")
            point = _points([item["point"]], f"{field}.point", minimum=1)[0]
            if item["height"] not in HEIGHTS:
                raise ValueError(f"{field}.height must be one of {HEIGHTS}, got {item['height']!r}")
            route.append(Waypoint(float(point[0]), float(point[1]), item["height"]))

        return cls(name, description, walls, polygons["overhead"], polygons["low"], start, goal, route, gait,
                   polygons["occluded"])

    @classmethod
    def from_toml(cls, text: str, source: str = "course", gait: GaitParams = GaitParams()) -> "Course":
        """Course from the text of a course file; ``source`` names it in errors."""
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as error:
            raise ValueError(f"{source} is not valid TOML: {error}") from error
        return cls.from_dict(data, gait)

    def to_dict(self) -> dict:
        """The course as ``from_dict`` reads it (lists of floats: TOML- and msgpack-ready); a closed wall comes
        back as its points with the first repeated at the end."""
        def points(array) -> list:
            return np.asarray(array, dtype=float).tolist()

        return {
            "name": self.name,
            "description": self.description,
            "walls": [{"points": points(wall.points), "thickness": float(wall.thickness)} for wall in self.walls],
            "overhead": [{"polygon": points(polygon)} for polygon in self.overhead],
            "low": [{"polygon": points(polygon)} for polygon in self.low],
            "occluded": [{"polygon": points(polygon)} for polygon in self.occluded],
            "start": {"x": list(self.start.x), "y": list(self.start.y), "heading": list(self.start.heading)},
            "goal": {"polygon": points(self.goal)},
            "route": [{"point": [point.x, point.y], "height": point.height} for point in self.route],
        }

    # ---------------------------------------------------------------- queries

    @property
    def route_points(self) -> np.ndarray:
        """(n, 2) route waypoints."""
        return np.array([[w.x, w.y] for w in self.route])

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of all geometry, walls included."""
        everything = np.vstack([w.points for w in self.walls] + list(self.overhead) + list(self.low) + [self.goal])
        return (*everything.min(axis=0), *everything.max(axis=0))

    def in_goal(self, points) -> np.ndarray:
        """Whether points (..., 2) lie in the goal region."""
        return points_in_polygon(points, self.goal)

    def polygon_clearance(self, polygons, height: str, within: float | None = None) -> np.ndarray:
        """Distance (m) from polygons (..., k, 2) to everything that stops the ``height`` gait; 0 if touching.
        With ``within``, larger distances come back as ``within``."""
        if height not in HEIGHTS:
            raise ValueError(f"height must be one of {HEIGHTS}, got {height!r}")
        return self._clearance_to(polygons, self._obstacles[height], within)

    def clearance(self, poses, height: str, within: float | None = None) -> np.ndarray:
        """Distance (m) from the robot's footprint at poses (..., 3) to what stops the ``height`` gait."""
        return self.polygon_clearance(self.footprint(poses), height, within)

    def overhead_clearance(self, poses, within: float | None = None) -> np.ndarray:
        """Distance (m) from the robot's footprint at poses (..., 3) to the overhead obstacles only
        (inf, or ``within``, if there are none)."""
        polys = self.footprint(poses)
        if self._overhead_only is None:
            return np.full(polys.shape[:-2], np.inf if within is None else within)
        return self._clearance_to(polys, self._overhead_only, within)

    @staticmethod
    def _clearance_to(polygons, obstacles: _Obstacles, within: float | None) -> np.ndarray:
        polys = np.asarray(polygons, dtype=float)
        lead = polys.shape[:-2]
        flat = np.ascontiguousarray(polys.reshape((-1,) + polys.shape[-2:]))
        gap = _polygon_gaps(flat, obstacles.edge_start, obstacles.edge_end, obstacles.edge_radius, obstacles.vertices,
                            obstacles.polygon_points, obstacles.polygon_offsets, np.inf if within is None else within)
        return gap.reshape(lead)

    def footprint(self, poses) -> np.ndarray:
        """Corners (..., 4, 2) of the robot's rectangle at poses (..., 3)."""
        return footprint(poses, self.gait.robot_length, self.gait.robot_width)

    # ---------------------------------------------------------------- internals

    def _collect(self, height: str) -> _Obstacles:
        polygons = list(self.low) + (list(self.overhead) if height == "high" else [])
        return self._collect_polygons(polygons, self.walls)

    @staticmethod
    def _collect_polygons(polygons, walls=()) -> _Obstacles:
        starts, ends, radii, vertices = [], [], [], []
        for wall in walls:
            starts.append(wall.points[:-1])
            ends.append(wall.points[1:])
            radii.append(np.full(len(wall.points) - 1, 0.5 * wall.thickness))
            vertices.append(wall.points)
        for poly in polygons:
            starts.append(poly)
            ends.append(np.roll(poly, -1, axis=0))
            radii.append(np.zeros(len(poly)))
            vertices.append(poly)
        offsets = np.cumsum([0] + [len(poly) for poly in polygons]).astype(np.int64)
        points = np.vstack(polygons) if polygons else np.zeros((0, 2))
        return _Obstacles(np.vstack(starts), np.vstack(ends), np.concatenate(radii), np.vstack(vertices),
                          tuple(polygons), np.ascontiguousarray(points, dtype=float), offsets)

    def _validate_layout(self) -> None:
        margin = self.gait.half_diagonal
        start_gap = float(self.polygon_clearance(self.start.polygon, "high"))
        if start_gap < margin:
            raise ValueError(
                f"start region comes within {start_gap:.3f} m of a wall or obstacle; expected at least "
                f"{margin:.3f} m (the robot's half-diagonal) so every start pose is collision-free"
            )
        if np.any(points_in_polygon(self.start.polygon, self.goal)) or np.any(
            points_in_polygon(self.goal, self.start.polygon)
        ) or self._edges_cross(self.start.polygon, self.goal):
            raise ValueError("start region overlaps the goal region; expected them to be disjoint")
        last = self.route[-1]
        if not self.in_goal(np.array([last.x, last.y])):
            raise ValueError(f"route must end inside the goal region; its last waypoint ({last.x}, {last.y}) is outside")
        if not self._goal_reachable():
            raise ValueError(
                f"goal region is unreachable from the start region for a robot {self.gait.robot_width} m wide "
                "(walls and low obstacles leave no passage; overhead obstacles count as passable)"
            )

    @staticmethod
    def _edges_cross(poly_a: np.ndarray, poly_b: np.ndarray) -> bool:
        a, a_next = poly_a[:, None, :], np.roll(poly_a, -1, axis=0)[:, None, :]
        return bool(np.any(segment_distance(a, a_next, poly_b, np.roll(poly_b, -1, axis=0)) < 1e-12))

    def _goal_reachable(self) -> bool:
        """Flood fill on a grid of cells where a disc of the robot's half-width fits (low gait)."""
        xmin, ymin, xmax, ymax = self.bounds
        pad = self.gait.robot_width
        xs = np.arange(xmin - pad, xmax + pad, self.GRID_STEP)
        ys = np.arange(ymin - pad, ymax + pad, self.GRID_STEP)
        grid = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)
        cells = grid.reshape(-1, 2)
        obstacles = self._obstacles["low"]
        gap = point_segment_distance(cells[:, None, :], obstacles.edge_start, obstacles.edge_end) - obstacles.edge_radius
        free = gap.min(axis=1) > 0.5 * self.gait.robot_width
        for obstacle in obstacles.polygons:
            free &= ~points_in_polygon(cells, obstacle)
        labels, _ = ndimage.label(free.reshape(grid.shape[:2]))
        labels = labels.reshape(-1)
        in_start = points_in_polygon(cells, self.start.polygon) & free
        start_labels = set(labels[in_start]) - {0}
        if not start_labels:
            start_labels = {labels[np.argmin(np.linalg.norm(cells - self.start.centre[:2], axis=1))]} - {0}
        goal_labels = set(labels[self.in_goal(cells) & free]) - {0}
        return bool(start_labels & goal_labels)
