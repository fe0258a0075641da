"""Planning a mission from an arena: reference path, waypoints and leg domains (DESIGN §11).

The paper takes the deterministic planning stage as solved; here it is three pure functions of
the arena's free space (:class:`~srhc_pde.planning.arena.Arena`, already shrunk by the robot's half-width
when asked):

1. :func:`reference_path` — the shortest path for the point robot that keeps a clearance c from
   every wall: Dijkstra on the visibility graph of the free space shrunk by c (its reflex
   vertices, the start and the goal). :func:`plan_route` tries the clearances of
   :class:`PlanSettings` widest first, so the path stays in the middle of narrow gaps.
2. :func:`place_waypoints` — along the path, as far apart as allowed: legs no longer than
   ``max_leg_mm`` (the default resolution solves such a leg in a few seconds) whose chords keep
   clear of the walls, a leg ending wherever the path turns sharply, successive waypoints more
   than 2ε apart (the paper's condition, with a margin).
3. :func:`leg_domains` — for the segment q_{i−1} → q_i, the part of the free space within
   ``leg_width_mm / 2`` of it (and 2ε beyond its ends) that contains it (obstacles inside become
   holes): a domain in the leg's own frame (x along the segment, its goal disc E_i at the end)
   placed by a pose. It contains E_{i−1} and E_i because the path's clearance exceeds ε. In open
   floor a leg is a standard rectangle, so legs of one length share a solved field.

Deterministic: the same arena and request give the same plan.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .arena import Arena, ArenaError, polygon_parts, polygon_region
from ..core.domain import Domain, GoalDisc
from ..core.errors import DomainError
from ..core.geometry import Region

__all__ = ["PlanSettings", "Plan", "PlanError", "plan_route", "plan_mission", "mission_from_plan", "reference_path",
           "place_waypoints", "leg_domains", "leg_domain", "room_domain", "world_domain"]


class PlanError(ArenaError):
    """A request the planner cannot satisfy: start or goal not free, no path, a gap too narrow."""


@dataclass(frozen=True)
class PlanSettings:
    """How the planner lays out a mission (mm, degrees).

    Attributes
    ----------
    goal_radius_mm : float
        ε of every goal disc (the canonical legs' 20 mm).
    leg_width_mm : float
        The most room a leg's domain takes across its chord (the canonical legs are 100 mm wide);
        walls and obstacles clip it where they are nearer.
    max_leg_mm : float
        Longest leg (its chord).
    leg_step_mm : float
        A leg's domain is as long as its chord rounded up to a multiple of this (its start lies
        on the axis inside the domain), so that legs in open floor take a few standard shapes
        and share their fields.
    clearances_mm : tuple
        Path clearances tried, widest first; the narrowest must exceed ε.
    sharp_turn_deg : float
        A leg's chord turns by at most this from the path's direction at its ends, so that a
        sharp turn ends a leg (the next leg starts with the turn).
    chord_clearance_mm : float
        Least distance from a leg's chord to the walls.
    """

    goal_radius_mm: float = 20.0
    leg_width_mm: float = 140.0
    max_leg_mm: float = 200.0
    leg_step_mm: float = 20.0
    clearances_mm: tuple = (50.0, 45.0, 40.0, 35.0, 30.0, 25.0)
    sharp_turn_deg: float = 45.0
    chord_clearance_mm: float = 25.0

    def __post_init__(self):
        eps = self.goal_radius_mm
        if not (eps > 0 and self.leg_width_mm > 2 * eps and self.max_leg_mm > 3 * eps and self.leg_step_mm > 0):
            raise PlanError(f"plan settings: need goal radius > 0, leg width > 2 x radius, max leg > 3 x radius and "
                            f"leg step > 0, got {eps:g}, {self.leg_width_mm:g}, {self.max_leg_mm:g}, "
                            f"{self.leg_step_mm:g} mm")
        if not self.clearances_mm or min(self.clearances_mm) <= eps:
            raise PlanError(f"plan settings: every path clearance must exceed the goal radius {eps:g} mm, "
                            f"got {self.clearances_mm}")

    @property
    def min_spacing_mm(self) -> float:
        """Closest allowed successive waypoints: 2ε plus a quarter ε (the paper asks for > 2ε)."""
        return 2.25 * self.goal_radius_mm


@dataclass(frozen=True)
class Plan:
    """A planned route: the reference path, its waypoints and the leg domains."""

    arena: Arena
    start: tuple
    goal: tuple
    clearance_mm: float
    path: np.ndarray
    waypoints: np.ndarray
    #: :class:`~srhc_pde.missions.mission.MissionLeg` per leg: a domain in its leg frame and its placement
    legs: tuple
    plan_s: float

    @property
    def domains(self) -> tuple:
        """The legs' domains placed in the world frame."""
        return tuple(world_domain(leg) for leg in self.legs)

    @property
    def path_length_mm(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.path, axis=0).T)))


def _reflex_vertices(geom) -> np.ndarray:
    """Vertices where the free space turns reflex (only they can lie on a shortest path)."""
    from shapely.geometry.polygon import orient

    out = []
    for poly in polygon_parts(geom):
        poly = orient(poly, 1.0)  # exterior counter-clockwise, holes clockwise: free space on the left
        for ring in (poly.exterior, *poly.interiors):
            v = np.asarray(ring.coords)[:-1]
            e_in, e_out = v - np.roll(v, 1, axis=0), np.roll(v, -1, axis=0) - v
            cross = e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0]
            out.append(v[cross < -1e-9])
    return np.vstack(out) if out else np.zeros((0, 2))


def _segments_inside(geom, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mask of segments a[i] → b[i] that lie in ``geom`` (boundary included, to round-off)."""
    import shapely

    lines = shapely.linestrings(np.stack([a, b], axis=1))
    return shapely.covers(geom, lines)


def reference_path(free, start, goal) -> np.ndarray | None:
    """Shortest polygonal path from ``start`` to ``goal`` inside ``free`` (a shapely geometry), or
    None when they are not connected; vertices ``(m, 2)``, the start first."""
    import shapely
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    s, g = np.asarray(start[:2], float), np.asarray(goal[:2], float)
    region = free.buffer(1e-6)
    shapely.prepare(region)
    nodes = np.vstack([s, g, _reflex_vertices(free)])
    n = len(nodes)
    i, j = np.triu_indices(n, k=1)
    ok = _segments_inside(region, nodes[i], nodes[j])
    i, j = i[ok], j[ok]
    w = np.hypot(*(nodes[i] - nodes[j]).T)
    graph = coo_matrix((np.r_[w, w], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).tocsr()
    dist, pred = dijkstra(graph, indices=0, return_predecessors=True)
    if not np.isfinite(dist[1]):
        return None
    path, k = [1], 1
    while k != 0:
        k = int(pred[k])
        path.append(k)
    return nodes[path[::-1]]


def _check_endpoint(arena: Arena, p, what: str, need: float) -> float:
    d = arena.distance_to_walls(p)
    if not arena.contains(np.array([p[:2]]))[0]:
        raise PlanError(f"{arena.where}: the {what} ({p[0]:g}, {p[1]:g}) mm is {_where_outside(arena, p)}")
    if d < need:
        raise PlanError(f"{arena.where}: the {what} ({p[0]:g}, {p[1]:g}) mm is {d:.1f} mm from the nearest wall; "
                        f"the planner needs at least {need:g} mm (more than the goal radius)")
    return d


def _where_outside(arena: Arena, p) -> str:
    """Where a point outside the free space is: inside an obstacle, within the inflation of a wall,
    or outside the walls (with how far the free space is)."""
    import shapely

    pt = _point(p)
    away = f"{float(arena.free.distance(pt)):.1f} mm from the free space"
    original = arena.uninflated if arena.uninflated is not None else arena.free
    if arena.uninflated is not None and original.covers(pt):
        return (f"within {arena.inflation_mm:g} mm (the robot's half-width, --inflate) of a wall or obstacle "
                f"({float(original.boundary.distance(pt)):.1f} mm away)")
    if arena.occupied is not None:  # a map: its own verdict
        x0, y0, x1, y1 = arena.bounds
        if x0 <= p[0] <= x1 and y0 <= p[1] <= y1 and bool(arena.occupied(np.array([p[:2]], float))[0]):
            return f"inside an obstacle (occupied or unknown map cells; {away})"
    elif arena.walls is not None and arena.walls.covers(pt):
        return f"inside an obstacle ({away})"
    elif arena.walls is None and any(shapely.Polygon(part.exterior).covers(pt) for part in polygon_parts(original)):
        return f"inside an obstacle ({away})"
    return f"outside the arena's walls ({away})"


def _point(p):
    import shapely

    return shapely.Point(float(p[0]), float(p[1]))


def _bottleneck(arena: Arena, path: np.ndarray) -> tuple[np.ndarray, float]:
    """The narrowest place along ``path``: the point where the free space across the path (to the
    nearest wall and on, the other way, to the next) is narrowest, and that width."""
    import shapely
    from shapely.ops import nearest_points

    boundary = arena.free.boundary
    best, width = path[0], math.inf
    for a, b in zip(path[:-1], path[1:]):
        for p in np.linspace(a, b, max(2, int(np.hypot(*(b - a)) / 5.0) + 1)):
            pt = shapely.Point(p)
            near = np.asarray(nearest_points(pt, boundary)[1].coords[0])
            d1 = float(np.hypot(*(p - near)))
            if d1 < 1e-9:
                continue
            away = (p - near) / d1
            hit = shapely.LineString([p + 1e-6 * away, p + 1e5 * away]).intersection(boundary)
            d2 = float(shapely.distance(pt, hit)) if not hit.is_empty else math.inf
            if d1 + d2 < width:
                best, width = p, d1 + d2
    return best, width


def _onto(arena: Arena, free, p, clearance_p: float, c: float):
    """``p`` if it is in ``free``, else the nearest point of ``free`` when the segment to it keeps
    (almost) ``p``'s own clearance; None when it does not."""
    import shapely
    from shapely.ops import nearest_points

    pt = _point(p)
    if free.covers(pt):
        return np.asarray(p[:2], float)
    q = np.asarray(nearest_points(pt, free)[1].coords[0])
    stub = shapely.LineString([p[:2], q])
    return q if arena.shrunk(0.95 * min(clearance_p, c)).buffer(1e-6).covers(stub) else None


def _plan_path(arena: Arena, start, goal, settings: PlanSettings) -> tuple[np.ndarray, float]:
    need = min(settings.clearances_mm)
    ds = _check_endpoint(arena, start, "start", need)
    dg = _check_endpoint(arena, goal, "goal", need)
    for c in sorted(settings.clearances_mm, reverse=True):
        free = arena.shrunk(c)
        if free.is_empty:
            continue
        # a start or goal closer to the walls than c joins the path by a straight stub to the
        # nearest point of the shrunk free space, kept as far from the walls as it is itself
        ends = [_onto(arena, free, p, d, c) for p, d in ((start, ds), (goal, dg))]
        if any(e is None for e in ends):
            continue
        path = reference_path(free, ends[0], ends[1])
        if path is not None:
            path = np.vstack([np.asarray(start[:2])[None], path, np.asarray(goal[:2])[None]])
            keep = np.r_[True, np.hypot(*np.diff(path, axis=0).T) > 1e-9]
            return path[keep], c
    # why not: unreachable at any clearance, or only through a gap narrower than 2 x the least clearance
    if reference_path(arena.shrunk(1e-3), start, goal) is None:
        if arena.uninflated is not None:  # open before inflating: a gap the robot's half-width closes
            true = Arena(arena.name, arena.uninflated, arena.source)
            if reference_path(true.shrunk(1e-3), start, goal) is not None:
                p, width = _bottleneck(true, reference_path(true.shrunk(1e-3), start, goal))
                raise PlanError(f"{arena.where}: every path passes a gap too narrow for the robot: {width:.0f} mm wide "
                                f"near ({p[0]:.0f}, {p[1]:.0f}) mm, closed by inflating {arena.inflation_mm:g} mm "
                                f"each side (the robot's half-width); the planner needs "
                                f"{2 * (need + arena.inflation_mm):g} mm there")
        part = [p for p in polygon_parts(arena.free) if p.covers(_point(goal))]
        where = f"the goal's part of the free space (bounds {tuple(round(v) for v in part[0].bounds)} mm)" if part \
            else "the goal"
        raise PlanError(f"{arena.where}: no path from the start to the goal: {where} is not connected to the start")
    lo, hi, widest = 1e-3, need, None  # the largest clearance any path has, by bisection
    for _ in range(10):
        mid = 0.5 * (lo + hi)
        path = reference_path(arena.shrunk(mid), start, goal)
        lo, hi, widest = (mid, hi, path) if path is not None else (lo, mid, widest)
    p, width = _bottleneck(arena, widest if widest is not None else reference_path(arena.shrunk(1e-3), start, goal))
    raise PlanError(f"{arena.where}: every path passes a gap narrower than the robot needs: {width:.0f} mm wide "
                    f"near ({p[0]:.0f}, {p[1]:.0f}) mm; the planner needs {2 * need:g} mm (clearance {need:g} mm "
                    "each side)")


def place_waypoints(path: np.ndarray, arena: Arena, settings: PlanSettings, clearance: float) -> np.ndarray:
    """Waypoints along ``path`` (start first, goal last), greedily as far apart as allowed.

    From each waypoint the next is the farthest point of the path (sampled every 2 mm) such that
    the path between them is at most ``max_leg_mm`` long, the straight chord between them keeps
    ``chord_clearance_mm`` from every wall (at most 95 % of the path's ``clearance``, so the leg's
    domain holds it with room for the goal disc), and the chord turns by less than
    ``sharp_turn_deg`` from the path's direction at both ends (so a sharp turn ends a leg). Where
    no chord meets all that (a tight turn in a narrow passage), the turn limit is dropped, then
    the clearance lowered to just over the goal radius and the spacing to just over 2ε. Successive waypoints are more than
    ``min_spacing_mm`` apart (the paper's 2ε, with a margin); a final stretch shorter than that is
    merged into the previous leg, or shared with it where merging would exceed ``max_leg_mm``.
    """
    import shapely

    # chords tried: within the sharp-turn limit at the chord clearance; then any turn; then any
    # turn closer to the walls (down to just over the goal radius), before giving up
    chord_c = min(settings.chord_clearance_mm, 0.95 * clearance)
    regions = []
    for c in (chord_c, 1.05 * settings.goal_radius_mm):
        r = arena.shrunk(c).buffer(1e-6)
        shapely.prepare(r)
        regions.append(r)
    eps = settings.goal_radius_mm
    tiers = ((regions[0], math.radians(settings.sharp_turn_deg), settings.min_spacing_mm),
             (regions[0], math.pi, settings.min_spacing_mm), (regions[1], math.pi, 2.05 * eps))
    seg_len = np.hypot(*np.diff(path, axis=0).T)
    s_knots = np.concatenate([[0.0], np.cumsum(seg_len)])
    total = float(s_knots[-1])
    s = np.linspace(0.0, total, max(2, int(math.ceil(total / 2.0)) + 1))
    pts = np.column_stack([np.interp(s, s_knots, path[:, 0]), np.interp(s, s_knots, path[:, 1])])
    seg_of = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(path) - 2)
    heading = np.arctan2(*(np.diff(path, axis=0)[seg_of][:, ::-1].T))
    chosen = [0]
    while chosen[-1] < len(s) - 1:
        i = chosen[-1]
        cand = np.flatnonzero((s > s[i]) & (s - s[i] <= settings.max_leg_mm))
        chord = pts[cand] - pts[i]
        clen = np.hypot(*chord.T)
        along = np.arctan2(chord[:, 1], chord[:, 0])
        # the chord's direction against the path's at its end and at its start
        turn = np.maximum(np.abs(np.angle(np.exp(1j * (heading[cand] - along)))),
                          np.abs(np.angle(np.exp(1j * (heading[i] - along)))))
        for region, max_turn, spacing in tiers:
            ok = (clen >= spacing) & (turn <= max_turn)
            ok[ok] = _segments_inside(region, np.repeat(pts[i][None], ok.sum(), axis=0), pts[cand[ok]])
            good = cand[ok]
            if len(good):
                break
        if not len(good):
            if s[-1] - s[i] < settings.min_spacing_mm:  # the goal is just ahead: the last leg ends there
                chosen.append(len(s) - 1)
                break
            raise PlanError(f"{arena.where}: no leg fits from ({pts[i][0]:.0f}, {pts[i][1]:.0f}) mm along the path "
                            f"(the path turns too sharply, or its clearance is under the chord clearance "
                            f"{settings.chord_clearance_mm:g} mm)")
        chosen.append(int(good[-1]))
    if len(chosen) > 2 and np.hypot(*(pts[chosen[-1]] - pts[chosen[-2]])) < settings.min_spacing_mm:
        # a final stretch too short for a leg: merged into the previous leg when that stays within
        # max_leg_mm, else the last two legs share the stretch (the waypoint between them halfway)
        a, end = chosen[-3], chosen[-1]
        mid = (a + end) // 2
        ok = _segments_inside(regions[0], pts[[a, mid]], pts[[mid, end]]).all()
        if np.hypot(*(pts[end] - pts[a])) > settings.max_leg_mm and ok:
            chosen[-2] = mid
        else:
            del chosen[-2]
    return pts[chosen]


def leg_domain(free, a, b, settings: PlanSettings, name: str, where: str = "the plan", heading_step: float = 0.0,
               back_mm: float | None = None):
    """The leg from ``a`` to ``b`` (mm) in ``free`` (a shapely geometry): a
    :class:`~srhc_pde.missions.mission.MissionLeg` whose domain is in its own leg frame.

    The leg frame has its x axis along a → b and its origin ``L`` behind ``b``, where ``L`` is
    the chord |ab| rounded up to a multiple of ``leg_step_mm``; its goal disc sits at ``(L, 0)``.
    The domain is the part of ``free`` that holds the chord within the corridor
    ``[-2ε, L + 2ε] × [-w/2, w/2]`` (``w = leg_width_mm``). Where nothing clips the corridor the
    domain is the corridor itself, the same polygon for every leg of that length, so such legs
    share one field (the field cache is keyed in the leg frame); clipped domains have their
    vertices rounded to 1e-6 mm in the leg frame, so that the same leg planned again hashes alike.

    ``heading_step`` (rad, 0: none) rounds the leg's heading to a multiple of it; the goal stays
    at ``b`` and ``a`` then lies near the axis rather than on it (a recovery leg from a pose, so
    that nearby poses share a leg). ``back_mm`` (default 2ε) is how far the corridor reaches
    behind the leg's origin (a recovery leg gives a robot facing away from its goal room to turn).
    """
    import shapely
    from shapely import affinity

    from ..core.geometry import Pose
    from ..missions.mission import MissionLeg

    a, b = np.asarray(a[:2], float), np.asarray(b[:2], float)
    chord = float(np.hypot(*(b - a)))
    step = settings.leg_step_mm
    length = max(step, math.ceil(chord / step - 1e-9) * step)
    phi = math.atan2(*(b - a)[::-1])
    if heading_step > 0:
        phi = round(phi / heading_step) * heading_step
    c, s = math.cos(phi), math.sin(phi)
    pose = Pose(float(b[0] - length * c), float(b[1] - length * s), phi)
    eps, half = settings.goal_radius_mm, settings.leg_width_mm / 2
    back = 2 * eps if back_mm is None else float(back_mm)
    corridor = shapely.box(-back, -half, length + 2 * eps, half)
    # the free space in the leg frame: x' = c (x - x0) + s (y - y0), y' = -s (x - x0) + c (y - y0)
    local = affinity.affine_transform(free, [c, s, -s, c, -(c * pose.x + s * pose.y), s * pose.x - c * pose.y])
    a_local = pose.to_local(np.array([[a[0], a[1], 0.0]]))[0, :2]
    seg = shapely.LineString([a_local, (length, 0.0)])
    if local.buffer(1e-9).covers(corridor):
        poly = corridor
    else:
        parts = [p for p in polygon_parts(corridor.intersection(local)) if p.covers(seg)]
        if not parts:
            raise PlanError(f"{where}: the leg from ({a[0]:.0f}, {a[1]:.0f}) to ({b[0]:.0f}, {b[1]:.0f}) mm "
                            "leaves the free space")
        poly = parts[0]
        # fewer vertices, moving the boundary inwards only (never into an obstacle)
        simple = poly.buffer(-0.25, join_style="mitre").simplify(0.25).intersection(poly)
        simple = max(polygon_parts(simple), key=lambda p: p.area) if not simple.is_empty else poly
        if simple.covers(seg):
            poly = simple
        poly = shapely.set_precision(poly.buffer(-2e-6, join_style="mitre"), 1e-6)
        poly = max(polygon_parts(poly), key=lambda p: p.area)
    region = polygon_region(poly)
    domain = Domain(name, region, GoalDisc((float(length), 0.0), eps))
    if poly is corridor:  # a standard shape: named for its size, shared by every leg of that size
        size = f"{settings.leg_width_mm:g}x{length:g}" + ("" if back == 2 * eps else f"b{back:g}")
        domain = Domain(f"corridor-{size}", region, domain.goal)
    return MissionLeg(domain, pose, "")


def room_domain(free, goal, goal_radius_mm: float, name: str, where: str = "the plan") -> Domain:
    """The part of ``free`` (a shapely geometry, world frame) that holds ``goal`` (x, y mm), as a
    :class:`~srhc_pde.core.domain.Domain` with its goal disc there: one leg over the whole room.
    Vertices are rounded to 1e-6 mm, so that the same free space planned again hashes alike.

    Raises
    ------
    PlanError
        The goal is not ``goal_radius_mm`` inside ``free``.
    """
    import shapely

    gx, gy = float(goal[0]), float(goal[1])
    part = next((p for p in polygon_parts(free) if p.covers(shapely.Point(gx, gy))), None)
    if part is None or part.boundary.distance(shapely.Point(gx, gy)) <= goal_radius_mm:
        raise PlanError(f"{where}: the goal ({gx:g}, {gy:g}) mm is not {goal_radius_mm:g} mm inside the free space "
                        "(less the half-width), so no room leg ends there")
    part = max(polygon_parts(shapely.set_precision(part, 1e-6)), key=lambda p: p.area)
    try:
        return Domain(name, polygon_region(part), GoalDisc((gx, gy), goal_radius_mm))
    except DomainError as exc:
        raise PlanError(f"{where}: no room leg: {exc}") from None


def leg_domains(arena: Arena, waypoints: np.ndarray, settings: PlanSettings) -> list:
    """The legs between successive waypoints (:func:`leg_domain` in the arena's free space)."""
    return [leg_domain(arena.free, a, b, settings, f"{arena.name}-leg{i:02d}", arena.where)
            for i, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:]))]


def world_domain(leg):
    """A leg's domain placed in the world (a :class:`~srhc_pde.core.domain.Domain`, for plots and checks)."""
    d = leg.domain
    region = Region(leg.pose.points_to_world(d.region.outer), tuple(leg.pose.points_to_world(h) for h in d.region.holes))
    center = leg.pose.points_to_world(np.array([d.goal.center]))[0]
    return Domain(d.name, region, GoalDisc((float(center[0]), float(center[1])), d.goal.radius))


def plan_route(arena: Arena, start, goal, settings: PlanSettings | None = None) -> Plan:
    """Reference path, waypoints and leg domains from ``start`` (x, y mm, θ rad) to ``goal`` (x, y mm).

    Raises
    ------
    PlanError
        Start or goal outside the free space or too close to a wall (naming which and the
        distance), no path (naming the unreachable part), a gap narrower than the robot needs
        (naming where).
    """
    settings = settings or PlanSettings()
    t0 = time.perf_counter()
    start = tuple(float(v) for v in start)
    goal = tuple(float(v) for v in goal[:2])
    path, clearance = _plan_path(arena, start, goal, settings)
    waypoints = place_waypoints(path, arena, settings, clearance)
    legs = leg_domains(arena, waypoints, settings)
    return Plan(arena, start, goal, clearance, path, waypoints, tuple(legs), time.perf_counter() - t0)


def mission_from_plan(plan: Plan, profile="octoroach", model=None, name: str | None = None,
                      feedback_hz: float = 3.0, resolution=(None, None)):
    """The :class:`~srhc_pde.missions.mission.Mission` flying ``plan``: its domains as legs in the world frame.

    ``profile`` is a RobotProfile, its file or a built-in name; ``model`` defaults to the profile's
    identified ``[model]``, else 20 mm/s and σ = 0.25; ``resolution`` ``(h, n_theta)`` is for the
    fields (None: the default). The mission passes :func:`~srhc_pde.missions.mission.check_mission`.
    """
    from ..core.commands import RobotProfile, load_profile
    from ..missions.mission import Mission, check_mission
    from ..core.model import DubinsModel

    prof = profile if isinstance(profile, RobotProfile) else load_profile(profile)
    if model is None:
        model = DubinsModel(*(prof.model or (20.0, 0.25)))
    legs = plan.legs
    mission = Mission(name or f"{plan.arena.name}-plan", plan.start, model, prof, legs, float(feedback_hz),
                      tuple(resolution), None, "omega", "")
    check_mission(mission)
    return mission


def plan_mission(arena: Arena, start, goal, profile="octoroach", model=None, settings: PlanSettings | None = None,
                 inflate: float | None = None, **mission_options):
    """Plan a route (:func:`plan_route`) through ``arena`` inflated by the robot's half-width
    (``inflate`` mm, default the profile's ``half_width_mm``; 0 plans for the tracked point as the
    paper's model does) and return the mission that flies it (:func:`mission_from_plan`, which
    takes ``mission_options``: name, feedback_hz, resolution): the same Mission that
    :func:`~srhc_pde.missions.mission.load_mission` returns, flown by
    :meth:`SwitchingController.from_mission <srhc_pde.core.controller.SwitchingController.from_mission>`."""
    from ..core.commands import RobotProfile, load_profile
    from .arena import half_width

    prof = profile if isinstance(profile, RobotProfile) else load_profile(profile)
    planned = arena.inflated(half_width(prof, inflate))
    return mission_from_plan(plan_route(planned, start, goal, settings), prof, model, **mission_options)
