"""Missions: waypoints (x, y, z) in the ENU world frame (metres), airspeed and return to origin.

A mission file (TOML) gives either explicit waypoints::

    waypoints = [[-100, -100, 10], [100, -100, 10], [100, 100, 10]]
    airspeed_mps = 15.0          # optional; default: the aircraft's cruise airspeed
    return_to_origin = true
    acceptance_radius_m = 10.0

or a generated lawnmower survey over a rectangle::

    [survey]
    rectangle_m = [0, 0, 400, 300]   # xmin, ymin, xmax, ymax
    spacing_m = 40.0                 # distance between survey lines
    altitude_m = 12.0
    heading_deg = 0.0                # direction of the survey lines, counter-clockwise from east

The vehicle starts at ``start_m`` if given, otherwise at the first waypoint (the mission origin); the
route is then the remaining waypoints and, with ``return_to_origin``, the start again.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uasim.flightsim.aircraft import check_airspeed_mps
from uasim.config import check_finite, check_inside_bounds, check_positive, check_range, from_mapping, load_toml
from uasim.errors import InputError

__all__ = ["ALTITUDE_MARGIN_M", "DEFAULT_ORIGIN_LAT_DEG", "DEFAULT_ORIGIN_LON_DEG", "MISSION_DIR", "Mission", "SurveyConfig", "default_mission", "lawnmower", "list_missions", "load_mission"]

MISSION_DIR = Path(__file__).parent / "data" / "missions"

# Where the world origin lies on the Earth unless a mission says (WGS 84 degrees; the Black Forest).
DEFAULT_ORIGIN_LAT_DEG = 48.0
DEFAULT_ORIGIN_LON_DEG = 8.0

# Half-width (m) of the default altitude band around each leg's altitudes.
ALTITUDE_MARGIN_M = 3.0

# Guard against a survey spacing that is tiny for its rectangle (a typo such as 0.4 for 40).
_MAX_SURVEY_LINES = 10_000


def _as_points(name: str, value, allow_empty: bool = False) -> tuple[tuple[float, float, float], ...]:
    """Validate a list of (x, y, z) metres; return a tuple of float triples."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a list of [x_m, y_m, z_m] points, got {value!r}") from None
    if arr.size == 0 and allow_empty:
        return ()
    if arr.ndim != 2 or arr.shape[1] != 3 or arr.shape[0] == 0:
        raise InputError(f"{name} must be a non-empty list of [x_m, y_m, z_m] points, got {value!r}")
    bad = np.argwhere(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0, 0])
        raise InputError(f"{name} point {i + 1} {tuple(arr[i].tolist())} must be finite")
    return tuple(tuple(float(v) for v in row) for row in arr)


@dataclass(frozen=True)
class Mission:
    """A waypoint mission in the world frame (ENU, metres).

    ``waypoints_m``: (x, y, z) points in order. ``airspeed_mps``: commanded true airspeed, m/s, at most
    :data:`uasim.flightsim.aircraft.MAX_AIRSPEED_MPS` (100), ``None`` for the aircraft's cruise airspeed. ``return_to_origin``: fly back to the start at the end.
    ``acceptance_radius_m``: horizontal distance at which a waypoint counts as reached.
    ``start_m``: the start position; ``None`` starts at the first waypoint. ``start_heading_deg``:
    initial heading, counter-clockwise from east; ``None`` points at the first target.
    ``max_duration_s``: the run ends as ``timeout`` after this; ``None`` allows three times the
    route's flight time plus two minutes. ``altitude_band_m``: (lo, hi) altitudes (m) the vehicle
    must stay between for the whole mission; ``None`` gives each leg the band from the lower of its two
    end altitudes minus :data:`ALTITUDE_MARGIN_M` to the higher plus it (each waypoint's altitude
    +- 3 m). Leaving the band ends the run as ``altitude_violation``, so no planner completes an
    under-canopy mission by flying above the trees. ``origin_lat_deg``, ``origin_lon_deg``: the
    geodetic position (WGS 84, degrees) of the world origin, for GNSS fixes in recordings (default
    :data:`DEFAULT_ORIGIN_LAT_DEG`, :data:`DEFAULT_ORIGIN_LON_DEG`, a forest in south-west Germany; the
    origin's height is the simulation's ``site_altitude_m``).
    """

    waypoints_m: tuple[tuple[float, float, float], ...]
    airspeed_mps: float | None = None
    return_to_origin: bool = True
    acceptance_radius_m: float = 10.0
    start_m: tuple[float, float, float] | None = None
    start_heading_deg: float | None = None
    max_duration_s: float | None = None
    altitude_band_m: tuple[float, float] | None = None
    origin_lat_deg: float = DEFAULT_ORIGIN_LAT_DEG
    origin_lon_deg: float = DEFAULT_ORIGIN_LON_DEG
    name: str = "mission"

    def __post_init__(self) -> None:
        pts = _as_points("waypoints_m", self.waypoints_m)
        object.__setattr__(self, "waypoints_m", pts)
        if self.airspeed_mps is not None:
            object.__setattr__(self, "airspeed_mps", check_airspeed_mps("airspeed_mps", self.airspeed_mps))
        if not isinstance(self.return_to_origin, bool):
            raise InputError(f"return_to_origin must be true or false, got {self.return_to_origin!r}")
        object.__setattr__(self, "acceptance_radius_m", check_positive("acceptance_radius_m", self.acceptance_radius_m))
        if self.start_m is not None:
            start = np.asarray(self.start_m, dtype=float) if _is_numeric_seq(self.start_m) else None
            if start is None or start.shape != (3,) or not np.all(np.isfinite(start)):
                raise InputError(f"start_m must be a finite [x_m, y_m, z_m] point, got {self.start_m!r}")
            object.__setattr__(self, "start_m", tuple(float(v) for v in start))
        elif len(pts) < 2:
            raise InputError(
                f"a mission without start_m needs at least 2 waypoints (the first is the start), got {len(pts)}"
            )
        if self.start_heading_deg is not None:
            object.__setattr__(self, "start_heading_deg", check_finite("start_heading_deg", self.start_heading_deg))
        if self.max_duration_s is not None:
            object.__setattr__(self, "max_duration_s", check_positive("max_duration_s", self.max_duration_s))
        if self.altitude_band_m is not None:
            band = np.asarray(self.altitude_band_m, dtype=float) if _is_numeric_seq(self.altitude_band_m) else None
            if band is None or band.shape != (2,) or not np.all(np.isfinite(band)) or not band[0] < band[1]:
                raise InputError(
                    f"altitude_band_m must be [lo_m, hi_m] with lo_m < hi_m, got {self.altitude_band_m!r}"
                )
            object.__setattr__(self, "altitude_band_m", (float(band[0]), float(band[1])))
            outside = [(label, p) for label, p in self._labelled_points() if not band[0] <= p[2] <= band[1]]
            if outside:
                label, p = outside[0]
                raise InputError(
                    f"{label} altitude {p[2]!r} m is outside altitude_band_m [{band[0]:g}, {band[1]:g}]"
                )
        object.__setattr__(self, "origin_lat_deg", check_range("origin_lat_deg", self.origin_lat_deg, -90.0, 90.0))
        object.__setattr__(self, "origin_lon_deg", check_range("origin_lon_deg", self.origin_lon_deg, -180.0, 180.0))
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"name must be a non-empty string, got {self.name!r}")

    def _labelled_points(self) -> list[tuple[str, tuple[float, float, float]]]:
        labelled = [(f"waypoint {i + 1}", p) for i, p in enumerate(self.waypoints_m)]
        if self.start_m is not None:
            labelled.insert(0, ("start_m", self.start_m))
        return labelled

    def altitude_bands_m(self) -> np.ndarray:
        """(K, 2) the (lo, hi) altitude band (m) of each leg, leg k ending at ``route_m()[k]``: the
        mission's ``altitude_band_m``, or each leg's end altitudes -+ :data:`ALTITUDE_MARGIN_M`."""
        route = self.route_m()
        if self.altitude_band_m is not None:
            return np.tile(np.asarray(self.altitude_band_m, dtype=float), (route.shape[0], 1))
        z = np.concatenate([[self.origin_m[2]], route[:, 2]])
        lo = np.minimum(z[:-1], z[1:]) - ALTITUDE_MARGIN_M
        hi = np.maximum(z[:-1], z[1:]) + ALTITUDE_MARGIN_M
        return np.column_stack([lo, hi])

    @property
    def origin_m(self) -> tuple[float, float, float]:
        """Start position (x, y, z) in metres: ``start_m`` or the first waypoint."""
        return self.start_m if self.start_m is not None else self.waypoints_m[0]

    def route_m(self) -> np.ndarray:
        """(K, 3) the targets in the order flown (metres), ending with the origin if returning."""
        targets = list(self.waypoints_m if self.start_m is not None else self.waypoints_m[1:])
        if self.return_to_origin:
            targets.append(self.origin_m)
        return np.asarray(targets, dtype=float).reshape(-1, 3)

    @property
    def waypoints_total(self) -> int:
        """Number of targets to reach, the return to origin included."""
        return int(self.route_m().shape[0])

    def start_heading_rad(self) -> float:
        """Initial heading (rad, counter-clockwise from east): given, or toward the first target."""
        if self.start_heading_deg is not None:
            return math.radians(self.start_heading_deg)
        first = self.route_m()[0]
        o = self.origin_m
        return math.atan2(first[1] - o[1], first[0] - o[0])

    def route_length_m(self) -> float:
        """Length (m) of the straight legs from the origin through every target."""
        pts = np.vstack([np.asarray(self.origin_m)[None, :], self.route_m()])
        return float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))

    def path_points_m(self, spacing_m: float = 8.0) -> np.ndarray:
        """(K, 3) points along the straight legs from the origin through every target, at most
        ``spacing_m`` metres apart, both ends of every leg included (the planned path, for a scene to
        prepare its geometry along)."""
        spacing_m = check_positive("spacing_m", spacing_m)
        pts = np.vstack([np.asarray(self.origin_m, float)[None, :], self.route_m()])
        out = [pts[:1]]
        for a, b in zip(pts[:-1], pts[1:]):
            n = max(1, math.ceil(float(np.linalg.norm(b - a)) / spacing_m))
            out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
        return np.vstack(out)

    def check_inside(self, bounds_m) -> None:
        """Raise InputError naming the first waypoint (1-based) or start outside the scene bounds.

        ``bounds_m`` is ``(xmin, ymin, xmax, ymax)`` or ``(xmin, ymin, zmin, xmax, ymax, zmax)``
        in metres; only x and y are checked (flying above the scene's top is allowed).
        """
        labelled = self._labelled_points()
        check_inside_bounds([p for _, p in labelled], bounds_m, lambda i: labelled[i][0])


def _is_numeric_seq(value) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


@dataclass(frozen=True)
class SurveyConfig:
    """A lawnmower survey: parallel lines ``spacing_m`` apart over ``rectangle_m`` at ``altitude_m``.

    ``rectangle_m`` = (xmin, ymin, xmax, ymax) in metres; ``heading_deg`` is the direction of the lines,
    counter-clockwise from east (0 = lines run east-west).
    """

    rectangle_m: tuple[float, ...]
    spacing_m: float
    altitude_m: float
    heading_deg: float = 0.0

    def __post_init__(self) -> None:
        rect = np.asarray(self.rectangle_m, dtype=float) if _is_numeric_seq(self.rectangle_m) else None
        if rect is None or rect.shape != (4,) or not np.all(np.isfinite(rect)):
            raise InputError(f"rectangle_m must be [xmin, ymin, xmax, ymax] in metres, got {self.rectangle_m!r}")
        if not (rect[0] < rect[2] and rect[1] < rect[3]):
            raise InputError(f"rectangle_m must have xmin < xmax and ymin < ymax, got {self.rectangle_m!r}")
        object.__setattr__(self, "rectangle_m", tuple(float(v) for v in rect))
        object.__setattr__(self, "spacing_m", check_positive("spacing_m", self.spacing_m))
        object.__setattr__(self, "altitude_m", check_finite("altitude_m", self.altitude_m))
        object.__setattr__(self, "heading_deg", check_finite("heading_deg", self.heading_deg))


def lawnmower(rectangle_m, spacing_m: float, altitude_m: float, heading_deg: float = 0.0) -> np.ndarray:
    """(K, 3) waypoints (m) of a boustrophedon survey: lines along ``heading_deg`` clipped to the rectangle.

    Lines are ``spacing_m`` apart and centred across the rectangle (the outer lines are half a spacing
    inside its edges, or one line through the middle when it is narrower than ``spacing_m``); the
    direction alternates line by line and each line contributes its two end points.
    """
    cfg = SurveyConfig(tuple(rectangle_m) if _is_numeric_seq(rectangle_m) else rectangle_m,
                       spacing_m, altitude_m, heading_deg)
    xmin, ymin, xmax, ymax = cfg.rectangle_m
    h = math.radians(cfg.heading_deg)
    u = np.array([math.cos(h), math.sin(h)])  # along the lines
    n = np.array([-math.sin(h), math.cos(h)])  # across the lines
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]])
    w = corners @ n
    width = float(w.max() - w.min())
    n_lines = max(1, math.ceil(width / cfg.spacing_m - 1e-9))
    if n_lines > _MAX_SURVEY_LINES:
        raise InputError(
            f"spacing_m {cfg.spacing_m!r} gives {n_lines} survey lines over rectangle_m {cfg.rectangle_m!r}; "
            f"at most {_MAX_SURVEY_LINES} are allowed"
        )
    centre = 0.5 * (w.max() + w.min())
    offsets = centre + (np.arange(n_lines) - 0.5 * (n_lines - 1)) * cfg.spacing_m
    # Clip each line p(s) = offset * n + s * u to the rectangle, one slab per axis.
    s_lo = np.full(n_lines, -np.inf)
    s_hi = np.full(n_lines, np.inf)
    for axis, (lo, hi) in enumerate(((xmin, xmax), (ymin, ymax))):
        base = offsets * n[axis]
        if abs(u[axis]) > 1e-12:
            a = (lo - base) / u[axis]
            b = (hi - base) / u[axis]
            s_lo = np.maximum(s_lo, np.minimum(a, b))
            s_hi = np.minimum(s_hi, np.maximum(a, b))
    start = offsets[:, None] * n + s_lo[:, None] * u
    end = offsets[:, None] * n + s_hi[:, None] * u
    flip = np.arange(n_lines) % 2 == 1
    first = np.where(flip[:, None], end, start)
    second = np.where(flip[:, None], start, end)
    xy = np.stack([first, second], axis=1).reshape(-1, 2)
    # Round-off can put an end point a hair outside the rectangle.
    xy[:, 0] = np.clip(xy[:, 0], xmin, xmax)
    xy[:, 1] = np.clip(xy[:, 1], ymin, ymax)
    return np.column_stack([xy, np.full(xy.shape[0], cfg.altitude_m)])


def list_missions() -> list[str]:
    """Names of the missions shipped in ``flightsim/data/missions``."""
    return sorted(p.stem for p in MISSION_DIR.glob("*.toml"))


def _resolve(name_or_path: str | os.PathLike) -> Path:
    path = Path(name_or_path)
    if path.suffix == "" and not path.exists():
        shipped = MISSION_DIR / f"{path.name}.toml"
        if shipped.is_file():
            return shipped
        raise InputError(
            f"unknown mission {str(name_or_path)!r}; give a .toml file or one of: {', '.join(list_missions())}"
        )
    return path


def load_mission(name_or_path: str | os.PathLike = "default") -> Mission:
    """Read a mission TOML file (or a shipped mission by name); bad or unknown keys are named errors."""
    path = _resolve(name_or_path)
    data = dict(load_toml(path))
    source = str(path)
    allowed = sorted([f.name for f in dataclasses.fields(Mission) if f.name != "waypoints_m"] + ["waypoints", "survey"])
    unknown = sorted(set(data) - set(allowed))
    if unknown:
        raise InputError(f"unknown key {unknown[0]!r} in {source}; allowed keys: {', '.join(allowed)}")
    if "waypoints_m" in data:
        raise InputError(f"in {source} give the waypoints as 'waypoints', not 'waypoints_m'")
    has_wp, has_survey = "waypoints" in data, "survey" in data
    if has_wp == has_survey:
        which = "both" if has_wp else "neither"
        raise InputError(f"{source} must give either 'waypoints' or a [survey] table, not {which}")
    if has_survey:
        survey = data.pop("survey")
        if not isinstance(survey, dict):
            raise InputError(f"'survey' in {source} must be a table ([survey]), got {survey!r}")
        cfg = from_mapping(SurveyConfig, survey, source=f"{source} [survey]")
        waypoints = lawnmower(cfg.rectangle_m, cfg.spacing_m, cfg.altitude_m, cfg.heading_deg)
        data["waypoints_m"] = tuple(map(tuple, waypoints.tolist()))
    else:
        data["waypoints_m"] = data.pop("waypoints")
    data.setdefault("name", path.stem)
    return from_mapping(Mission, data, source=source)


def default_mission(
    bounds_m=None,
    *,
    side_m: float = 200.0,
    altitude_m: float = 10.0,
    margin_m: float = 50.0,
    airspeed_mps: float | None = None,
) -> Mission:
    """A square waypoint loop that starts and ends at its first corner (the paper's Fig. 4 mission).

    The square has sides ``side_m`` (m) at ``altitude_m`` (m), is centred in ``bounds_m``
    (xmin, ymin, xmax, ymax; the origin when ``None``) and shrinks to keep ``margin_m`` inside them.
    The corners are flown counter-clockwise from the south-west one.
    """
    side_m = check_positive("side_m", side_m)
    altitude_m = check_finite("altitude_m", altitude_m)
    margin_m = check_positive("margin_m", margin_m, allow_zero=True)
    if bounds_m is None:
        cx = cy = 0.0
        side = side_m
    else:
        b = np.asarray(bounds_m, dtype=float).reshape(-1)
        if b.size == 6:
            b = b[[0, 1, 3, 4]]
        if b.size != 4 or not np.all(np.isfinite(b)) or b[0] >= b[2] or b[1] >= b[3]:
            raise InputError(f"bounds_m must be (xmin, ymin, xmax, ymax) in metres, got {bounds_m!r}")
        cx, cy = 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])
        side = min(side_m, float(min(b[2] - b[0], b[3] - b[1])) - 2.0 * margin_m)
        if side <= 0:
            raise InputError(
                f"scene bounds {tuple(b.tolist())} are too small for a default mission with margin_m {margin_m!r}"
            )
    h = 0.5 * side
    corners = [(cx - h, cy - h), (cx + h, cy - h), (cx + h, cy + h), (cx - h, cy + h)]
    return Mission(
        waypoints_m=tuple((float(x), float(y), altitude_m) for x, y in corners),
        airspeed_mps=airspeed_mps,
        return_to_origin=True,
        name="default",
    )
