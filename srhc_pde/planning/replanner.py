"""Re-planning in flight: the receding horizon of the paper's §3 (DESIGN §12).

A :class:`Replanner` holds the true arena (with obstacles added and removed while the robot
flies), the goal, the robot's profile and model, and the fields it has solved. Its
:meth:`~Replanner.controller` flies a plan like
:class:`~srhc_pde.core.controller.SwitchingController` and re-plans

- from the robot's pose when it leaves its leg's domain other than through the goal disc (leaving
  into the next leg's domain is a switch): a *recovery* leg from the pose rejoins the still-valid
  rest of the plan at the farthest waypoint one leg can reach, its domain taken from the true
  free space around the pose, so that a pose nearer a wall than the planning clearance can still
  start one; a pose from which no command can clear the walls (:meth:`Replanner.clears`) ends
  the run with a Stop that says so;
- at each waypoint reached, the rest of the route: when the arena changed since the last plan
  (``replan="on_change"``) or always (``"every_waypoint"``, the paper's receding horizon). The
  rest is planned from the waypoint; where the arena did not change the route it would give
  (the same shortest path), the old legs are kept as they are;
- at once, from the pose, when an arena change reaches the current leg's domain (after the
  half-width); a change that reaches only later legs re-plans them while the robot flies on.

Legs are planned in their own frames (:func:`~srhc_pde.planning.planner.leg_domain`), so the
field of a domain congruent to one already solved — the same leg-frame polygon to 1e-6 mm, as
every leg of one length in open floor is — costs no solve: the fields are kept in memory (the
last :data:`MEMORY_FIELDS`) and in the field cache on disk. A new field is written to the disk cache
on a background thread (:meth:`Replanner.flush` waits for the writes), so a re-plan does not wait for
its compression.

With ``horizon="room"`` a plan is one leg instead: the part of the planning free space that holds
the goal, flown by the best policy over the profile's commands (policy iteration,
:func:`~srhc_pde.numerics.policy.best_policy`) at :data:`ROOM_RESOLUTION`. That policy chooses the
way round the obstacles itself and its only exits are the walls (less the half-width), so a robot
that turns slowly is not lost at a leg's side; it costs a policy iteration over the room per arena
change (about a minute, cold, for the benchmark's 1.6 m room on 2 cores, against seconds a leg). A
pose outside that leg (nearer a wall than the half-width) starts with a recovery leg to it. In the
background (``blocking=False``), while a changed room's policy iteration runs, the robot flies a
*stopgap*: the first leg of the planner's route from its pose through the changed arena (quantized
ω*, seconds to solve), then the room leg as soon as it is ready (at the stopgap's goal it Stops
until then).

With ``blocking=True`` every re-plan finishes inside ``step`` and its seconds are reported as
:attr:`Command.replan_s <srhc_pde.core.controller.Command.replan_s>` (for simulation); otherwise
re-plans run on a background thread (the solves on local processes or a Dask cluster) and the
controller commands Stop only while the robot has no valid leg.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ..core.commands import RobotProfile, load_profile
from ..core.errors import DomainError
from ..core.geometry import Pose
from ..core.legs import Leg
from ..core.model import DubinsModel
from .arena import Arena, ArenaError, eroded, half_width, polygon_parts
from .planner import PlanError, PlanSettings, leg_domain, plan_route, room_domain, world_domain

__all__ = ["Replanner", "PlacedLeg", "HORIZONS", "ROOM_RESOLUTION", "CLEAR_STRAIGHT_MM", "MEMORY_FIELDS",
           "RECOVERY_HEADING_STEP",
           "RECOVERY_LATTICE_MM", "RECOVERY_NEAR_MM", "RECOVERY_MARGIN_MM", "RECOVERY_SMALLER_MARGINS_MM", "RECOVERY_RING"]

#: How far a straight command must keep clear of the walls to count as clearing them (mm).
CLEAR_STRAIGHT_MM = 40.0
#: A recovery leg's heading is a multiple of this (rad) and its room near the pose is taken around
#: the nearest point of a lattice this fine (mm): nearby recoveries share a leg and its field.
RECOVERY_HEADING_STEP = math.radians(5.0)
RECOVERY_LATTICE_MM = 10.0
#: A recovery leg may use the true free space (less a margin) this near that lattice point (mm; at
#: least the half-width and a lattice step, to reach the planning free space from a pose at the
#: wall): room for a pose inside the half-width band, without leading the robot on towards the wall. A
#: pose nearer the walls than the margin gets the largest of the smaller margins it lies inside by
#: more than half of it (else half its own distance), so that its recovery leg still holds it.
RECOVERY_NEAR_MM = 30.0
RECOVERY_MARGIN_MM = 5.0
RECOVERY_SMALLER_MARGINS_MM = (2.0, 0.5)
#: The other points a recovery leg to clear floor may lead to: this many directions round the pose,
#: at these fractions of the longest first recovery leg (when the nearest clear point gives no leg).
RECOVERY_RING = (16, (1.0, 0.75, 0.5))
#: Fields a re-planner keeps in memory (about 30–40 MB each at the default resolution).
MEMORY_FIELDS = 24
#: What a plan is made of: the planner's legs, or one leg over the room flown by the best policy.
HORIZONS = ("legs", "room")
#: The room leg's resolution (h mm, nθ) unless ``resolution`` says otherwise. Measured (scratch, 200
#: recovery runs of ``validation/bench_replan``'s room, slow profile, 3 Hz, no re-planning): 0.975 of
#: runs at the goal at 4 mm / 32 headings (86 s of policy iteration), 0.965 at 6 mm / 32 (39 s),
#: 0.885 at 8 mm / 16 (6 s); the default 1 mm / 64 would be about 90 M unknowns.
ROOM_RESOLUTION = (4.0, 32)


@dataclass(frozen=True)
class PlacedLeg:
    """A leg of a plan: the controller's leg and its domain in the world (a shapely polygon)."""

    leg: Leg
    world: object


def _solve_job(job):
    from ..missions.cache import solve_cached

    domain, model, h, n_theta = job
    return solve_cached(domain, model, h, n_theta)


class Replanner:
    """Plans, and re-plans in flight, a route to ``goal`` through ``arena`` (see the module docstring).

    Parameters
    ----------
    arena : Arena
        The true arena (walls and obstacles as they are).
    goal : (x, y)
        The final goal, mm.
    profile : RobotProfile, str or path
        The robot's command table (a built-in name, a file, or a profile).
    model : DubinsModel, optional
        Default: the profile's identified ``[model]``, else 20 mm/s and σ = 0.25.
    settings : PlanSettings, optional
    inflate : float, optional
        How far (mm) plans keep the tracked point off walls and obstacles; default the profile's
        half-width, 0 for the point robot of the paper's model.
    cache_dir : path, optional
        The field cache (default: the package's).
    workers, scheduler
        Where new fields are solved: local processes, or a Dask scheduler.
    resolution : (h, n_theta)
        The fields' resolution (None: the default; for the room leg :data:`ROOM_RESOLUTION`).
    horizon : str
        One of :data:`HORIZONS`: ``"legs"`` (the planner's legs, quantized ω*) or ``"room"`` (one
        leg over the room, the best policy; see the module docstring).
    """

    def __init__(self, arena: Arena, goal, profile="octoroach", model=None, settings: PlanSettings | None = None,
                 inflate: float | None = None, cache_dir=None, workers: int = 1, scheduler=None,
                 resolution=(None, None), horizon: str = "legs"):
        if horizon not in HORIZONS:
            raise ArenaError(f"horizon must be one of {', '.join(HORIZONS)}, got {horizon!r}")
        self.profile = profile if isinstance(profile, RobotProfile) else load_profile(profile)
        self.model = model if model is not None else DubinsModel(*(self.profile.model or (20.0, 0.25)))
        self.settings = settings or PlanSettings()
        self.inflate = half_width(self.profile, inflate)
        if not (math.isfinite(self.inflate) and self.inflate >= 0):
            raise ArenaError(f"{arena.where}: inflate must be a finite number of mm >= 0, got {inflate!r}")
        self.goal = (float(goal[0]), float(goal[1]))
        self.cache_dir, self.workers, self.scheduler = cache_dir, workers, scheduler
        self.horizon = horizon
        self.resolution = tuple(resolution)
        if horizon == "room" and self.resolution == (None, None):
            self.resolution = ROOM_RESOLUTION
        self._room: tuple | None = None  # (planning free space digest, its room leg)
        self._lock = threading.RLock()
        self._base = arena
        self._added: dict[str, object] = {}
        self._next_id = 0
        self._version = 0
        self._blocked: list[tuple[int, object]] = []  # (version, region a change took from the plans)
        self._free_cache: tuple | None = None
        self._fields: OrderedDict = OrderedDict()
        self._writer = ThreadPoolExecutor(1, thread_name_prefix="srhc-cache")  # cache writes, off the re-plan
        #: counts: fields solved, fields found in memory or on disk, recovery and rest re-plans
        self.counts = {"solved": 0, "reused": 0, "recoveries": 0, "rest_replans": 0, "stopgaps": 0}

    # -- the arena ------------------------------------------------------------------------------
    @property
    def version(self) -> int:
        """Incremented by every :meth:`update_arena`."""
        return self._version

    def free(self):
        """``(true free space, planning free space)`` as they are now (shapely geometries): the
        arena less the added obstacles, and that shrunk by the half-width."""
        with self._lock:
            if self._free_cache is None or self._free_cache[0] != self._version:
                import shapely

                true = self._base.free
                if self._added:
                    true = true.difference(shapely.unary_union(list(self._added.values())))
                planning = eroded(true, self.inflate) if self.inflate > 0 else true
                shapely.prepare(true)
                self._free_cache = (self._version, true, planning)
            return self._free_cache[1], self._free_cache[2]

    def arena(self) -> Arena:
        """The planning arena now: the true free space less the added obstacles, inflated."""
        true, planning = self.free()
        if planning.is_empty:
            raise PlanError(f"{self._base.where}: no free space is left after the changes and the "
                            f"{self.inflate:g} mm half-width")
        return Arena(self._base.name, planning, self._base.source, uninflated=true if self.inflate else None,
                     inflation_mm=self.inflate)

    def update_arena(self, add=None, remove=None, replace=None) -> list[str]:
        """Change the arena; callable at any time, also from another thread.

        Parameters
        ----------
        add : mapping or list, optional
            Obstacles to add: ``{id: polygon}`` (vertices in mm), or a list of polygons (ids
            assigned). A polygon is a sequence of ``(x, y)`` vertices or a shapely geometry.
        remove : list of str, optional
            Ids of added obstacles to remove (the arena's own walls and holes have none).
        replace : Arena, optional
            A whole new arena (e.g. from a new map_server map); the added obstacles are dropped.

        Returns
        -------
        list of str
            The ids of the obstacles added.

        Raises
        ------
        ArenaError
            A polygon that is not a valid area, an id already in use, an unknown id to remove.
        """
        import shapely

        items = list(add.items()) if isinstance(add, dict) else [(None, p) for p in (add or [])]
        polys = []
        for key, p in items:
            poly = p if hasattr(p, "geom_type") else shapely.Polygon(np.asarray(p, float).reshape(-1, 2))
            if not poly.is_valid or poly.area <= 0:
                raise ArenaError(f"obstacle {key or len(polys)}: not a valid polygon with an area (vertices in mm), "
                                 f"got {p!r}")
            polys.append((None if key is None else str(key), poly))
        with self._lock:
            for key in remove or []:
                if str(key) not in self._added:
                    raise ArenaError(f"no added obstacle has the id {key!r}; the ids are: "
                                     f"{', '.join(self._added) or 'none'} (the arena's own walls cannot be removed)")
            for key, _ in polys:
                if key is not None and key in self._added:
                    raise ArenaError(f"an obstacle with the id {key!r} is already there; remove it first")
            old_true, _ = self.free()
            if replace is not None:
                self._base, self._added = replace, {}
            for key in remove or []:
                del self._added[str(key)]
            ids = []
            for key, poly in polys:
                if key is None:
                    while f"obstacle-{self._next_id}" in self._added:
                        self._next_id += 1
                    key = f"obstacle-{self._next_id}"
                self._added[key] = poly
                ids.append(key)
            self._version += 1
            new_true, _ = self.free()
            lost = old_true.difference(new_true)
            if not lost.is_empty:
                self._blocked.append((self._version, lost.buffer(self.inflate) if self.inflate else lost))
            return ids

    def blocked_since(self, version: int):
        """The region (shapely) that arena changes after ``version`` took from the free space,
        grown by the half-width; None when none did."""
        import shapely

        with self._lock:
            parts = [region for v, region in self._blocked if v > version]
        return shapely.unary_union(parts) if parts else None

    def in_free_space(self, x: float, y: float) -> bool:
        """The tracked point ``(x, y)`` is in the true free space now."""
        import shapely

        true, _ = self.free()
        return bool(shapely.contains_xy(true, x, y))

    def covering_obstacle(self, x: float, y: float) -> str | None:
        """The id of an added obstacle covering ``(x, y)``, else None."""
        import shapely

        with self._lock:
            return next((k for k, p in self._added.items() if p.covers(shapely.Point(x, y))), None)

    # -- fields ---------------------------------------------------------------------------------
    def _placed(self, mission_legs, names=None, first=None) -> list[PlacedLeg]:
        """Fields for planned legs (memory, disk cache, else solved together), placed in the world;
        ``names`` default to the leg's domain name after the arena version it was planned in.
        ``first`` (a callable) is given the first placed leg as soon as its field is ready while
        later legs' fields are still being loaded or solved (the first new leg first); that same
        leg begins the result."""
        if names is None:
            names = [f"{self._version}:{m.domain.name}" for m in mission_legs]
        from ..missions.cache import cached, field_cache_path, load_cached

        h, n_theta = self.resolution
        paths = [field_cache_path(m.domain, self.model, h, n_theta, self.cache_dir) for m in mission_legs]
        loads = list(dict.fromkeys(p for p in paths if p not in self._fields and p.is_file()))
        for path in paths:
            if path in self._fields:
                self._fields.move_to_end(path)

        def place(k):
            return PlacedLeg(Leg(self._fields[paths[k]], mission_legs[k].pose, names[k]), _world_polygon(mission_legs[k]))

        head = []

        def publish(left: int) -> None:
            if first is not None and not head and left and paths[0] in self._fields:
                head.append(place(0))
                first(head[0])

        left = len(set(paths) - set(self._fields))
        publish(left)
        for path in loads:
            field = load_cached(path)  # None: the entry was damaged (or pruned meanwhile): solve it
            if field is not None:
                self._remember(path, field)
                left -= 1
                publish(left)
        todo = {}
        for m, path in zip(mission_legs, paths):
            if path not in self._fields and path not in todo:
                todo[path] = (m.domain, self.model, h, n_theta)
        self.counts["reused"] += len(paths) - len(todo)
        if todo:
            from ..parallel import run_tasks

            for path, field in zip(todo, run_tasks(_solve_job, list(todo.values()), self.workers, self.scheduler)):
                self._remember(path, cached(path, lambda field=field: field, writer=self._writer))
                self.counts["solved"] += 1
                left -= 1
                publish(left)
        return head[:1] + [place(k) for k in range(len(head), len(mission_legs))]

    def flush(self) -> None:
        """Wait until every field solved so far is written to the disk cache."""
        self._writer.submit(lambda: None).result()  # one writer thread: every earlier write is done

    def _remember(self, path, field) -> None:
        self._fields[path] = field
        self._fields.move_to_end(path)
        while len(self._fields) > MEMORY_FIELDS:
            self._fields.popitem(last=False)

    # -- planning -------------------------------------------------------------------------------
    def plan(self, start) -> list[PlacedLeg]:
        """A whole route from ``start`` (x, y mm, θ rad) to the goal through the arena as it is now."""
        if self.horizon == "room":
            room = self.room_leg()
            if room.leg.contains(start[0], start[1]):
                return [room]
            return self.recovery(start, [room], 0)
        return self._placed(plan_route(self.arena(), start, self.goal, self.settings).legs)

    def room_leg(self, first=None, stopgap=None) -> PlacedLeg:
        """The room leg for the arena as it is now (``horizon="room"``): the part of the planning
        free space that holds the goal, its best-policy field loaded, else solved (and cached);
        ``first`` is given it as for :meth:`recovery`. ``stopgap`` (a callable) is called first
        when the room's policy iteration has to run (its best policy is neither in memory nor on
        disk).

        Raises
        ------
        PlanError
            The goal is not in the planning free space, or too near its edge for the goal disc.
        """
        from ..missions.cache import field_cache_path
        from ..missions.fields import best_policy_legs, best_policy_path
        from ..missions.mission import MissionLeg

        _, planning = self.free()
        domain = room_domain(planning, self.goal, self.settings.goal_radius_mm, f"{self._base.name}-room",
                             self._base.where)
        digest = domain.digest()
        with self._lock:
            room = self._room[1] if self._room is not None and self._room[0] == digest else None
        if room is None:
            h, n_theta = self.resolution
            solved = field_cache_path(domain, self.model, h, n_theta, self.cache_dir)
            if stopgap is not None and solved not in self._fields and not solved.is_file():
                stopgap()  # the plain field is not solved: nor is its best policy
                stopgap = None
            plain = self._placed([MissionLeg(domain, Pose(0.0, 0.0, 0.0), "")], [f"{self._version}:{domain.name}"])[0]
            if stopgap is not None and not best_policy_path([plain.leg], 0, self.profile, self.model, self.cache_dir,
                                                            chained=False).is_file():
                stopgap()
            best = best_policy_legs([plain.leg], self.profile, self.model, self.cache_dir, chained=False)[0]
            room = PlacedLeg(best, plain.world)
            with self._lock:
                self._room = (digest, room)
        if first is not None:
            first(room)
        return room

    def rest(self, legs: list[PlacedLeg], i: int, first=None) -> list[PlacedLeg]:
        """The route on from the goal of ``legs[i]`` (a waypoint just reached): the old legs after
        it where they are still valid and the arena gives the same shortest path, else a new plan
        (``first`` as for the fields of :meth:`recovery`)."""
        start = legs[i].leg.goal_world()
        if self.horizon == "room":  # the room leg (the same one while the arena is)
            return [self.room_leg(first)]
        plan = plan_route(self.arena(), (start[0], start[1], 0.0), self.goal, self.settings)
        old = legs[i + 1:]
        old_wps = np.array([leg.leg.goal_world() for leg in old])
        # the same route to within a quarter of the goal radius (the path is sampled every 2 mm
        # from wherever it starts): the old legs, solved and valid, are kept
        if len(old) == len(plan.legs) and np.allclose(old_wps, plan.waypoints[1:], atol=self.settings.goal_radius_mm / 4):
            return old
        self.counts["rest_replans"] += 1
        return self._placed(plan.legs, first=first)

    def recovery(self, pose, legs: list[PlacedLeg], i: int, invalid=(), first=None) -> list[PlacedLeg]:
        """From a pose off the plan (``legs[i]`` being flown): one leg to the farthest goal of
        ``legs[i:]`` it can reach, then the rest of the plan; else two legs through a point on the
        way to such a goal; else a leg to a point well clear of the walls (the nearest, else one of
        :data:`RECOVERY_RING`) and a whole new route from there (or from the pose). The plan is
        rejoined only after the last leg in ``invalid`` (indices of legs an arena change reached).
        ``first``, a callable, is given the first new leg as soon as its field is ready while the
        others are still being loaded or solved.

        The recovery leg's domain reaches a tightest-turn diameter further behind its start than a
        planned leg (its chord shorter by as much), and is cut from the planning free space and, within
        :data:`RECOVERY_NEAR_MM` of the pose, the true free space less :data:`RECOVERY_MARGIN_MM`
        (less for a pose nearer the walls than that, :data:`RECOVERY_SMALLER_MARGINS_MM`)
        (so a pose nearer the walls than the planning clearance still starts a leg).

        Raises
        ------
        PlanError
            The pose is not in the free space, or no route leads on from it.
        """
        import shapely

        x, y = float(pose[0]), float(pose[1])
        true, planning = self.free()
        if not shapely.contains_xy(true, x, y):
            raise PlanError(f"the pose ({x:.1f}, {y:.1f}) mm is not in the free space")
        if self.horizon == "room":  # the room leg as the arena is now, with a leg to it from a pose outside
            stopgap = None if first is None else _Stopgap(lambda: self._stopgap(pose, first))
            room = self.room_leg(stopgap=stopgap)
            if stopgap is not None and stopgap.published:
                first = None  # the stopgap is the first new leg; the room follows it
            if room.leg.contains(x, y):
                if first is not None:
                    first(room)
                return [room]
            legs, i, invalid = [room], 0, ()
        s = self.settings
        eps = s.goal_radius_mm
        # the room near the pose: the true free space around the nearest point of a lattice, so
        # that recoveries from nearby poses (to the same waypoint, in nearly the same direction)
        # get the same domain and share its field
        cx, cy = (RECOVERY_LATTICE_MM * round(v / RECOVERY_LATTICE_MM) for v in (x, y))
        wall = float(true.boundary.distance(shapely.Point(x, y)))
        margin = next((m for m in (RECOVERY_MARGIN_MM, *RECOVERY_SMALLER_MARGINS_MM) if wall > 1.5 * m), wall / 2)
        reach = max(RECOVERY_NEAR_MM, self.inflate + RECOVERY_LATTICE_MM)
        near = shapely.Point(cx, cy).buffer(reach, quad_segs=8).intersection(eroded(true, margin))
        room = shapely.unary_union([planning, near])
        self.counts["recoveries"] += 1
        p = np.array([x, y])
        name = f"{self._base.name}-recovery"

        # the first recovery leg reaches a turning circle's diameter further back than a planned
        # leg (room for a robot facing away from its goal), and its chord is shorter by as much
        turn = self.turn_diameter_mm()
        back = 2 * eps + turn
        longest = max(s.max_leg_mm - turn, 1.5 * s.min_spacing_mm)

        def leg(a, b, free, holds_a: bool):
            """The leg a → b in ``free`` if it holds a (the pose, or a waypoint's disc) and b's disc."""
            try:
                m = leg_domain(free, a, b, s, name, heading_step=RECOVERY_HEADING_STEP,
                               back_mm=None if holds_a else back)
            except (PlanError, DomainError):  # no such leg, or its goal disc is not inside it
                return None
            d = m.domain
            ends = m.pose.to_local(np.array([[a[0], a[1], 0.0], [b[0], b[1], 0.0]]))[:, :2]
            clear = d.region.distance_to_boundary(ends)
            ok = d.contains(ends[:1])[0] and (clear[0] > eps or not holds_a) and clear[1] > eps
            return m if ok else None

        def fits(a, b, opening=True):
            return s.min_spacing_mm < float(np.hypot(*(np.asarray(b) - a))) <= (longest if opening else s.max_leg_mm)

        valid_after = max([i, *(k for k in invalid if k >= i)])  # the legs after it are all still valid
        goals = [(j, np.array(legs[j].leg.goal_world())) for j in range(len(legs) - 1, valid_after - 1, -1)]
        # one leg to the farthest goal of the plan it reaches
        for j, g in goals:
            m = leg(p, g, room, False) if fits(p, g) else None
            if m is not None:
                return self._placed([m]) + legs[j + 1:]
        # two legs, through a point on the way to a goal
        for j, g in goals:
            if not float(np.hypot(*(g - p))) <= longest + s.max_leg_mm:
                continue
            for frac in (0.5, 0.4, 0.6, 0.3, 0.7):
                mid = p + frac * (g - p)
                a = leg(p, mid, room, False) if fits(p, mid) else None
                b = leg(mid, g, planning, True) if a is not None and fits(mid, g, opening=False) else None
                if b is not None:
                    return self._placed([a, b], [f"{self._version}:{a.domain.name}"] * 2, first=first) + legs[j + 1:]
        # a leg to a point well clear of the walls (the nearest, pulled back to a first leg's reach,
        # else one in the planning free space on a ring round the pose, ahead of the robot first),
        # then a whole new route from there
        arena = self.arena()
        for mid in self._clear_points(arena.shrunk(max(s.clearances_mm)), planning, p, float(pose[2]), longest):
            a = leg(p, mid, room, False) if fits(p, mid) else None
            if a is not None:
                if self.horizon == "room":
                    return self._placed([a], first=first) + legs
                plan = plan_route(arena, (mid[0], mid[1], 0.0), self.goal, s)
                return self._placed([a, *plan.legs], first=first)
        if self.horizon == "room":
            raise PlanError(f"no recovery leg leads from ({x:.1f}, {y:.1f}) mm into the room leg")
        return self._placed(plan_route(arena, (x, y, float(pose[2])), self.goal, s).legs, first=first)

    def _stopgap(self, pose, first) -> bool:
        """Give ``first`` the first leg of the planner's route from ``pose`` through the arena as it
        is now, to fly while the room's policy iteration runs (background re-plans with
        ``horizon="room"``); False when the planner has none (the robot then stands)."""
        try:
            plan = plan_route(self.arena(), pose, self.goal, self.settings)
        except (PlanError, DomainError):  # no route from the pose (e.g. nearer a wall than the clearance)
            return False
        self.counts["stopgaps"] += 1
        first(self._placed(plan.legs[:1], [f"{self._version}:stopgap-{plan.legs[0].domain.name}"])[0])
        return True

    def _clear_points(self, clear, planning, p: np.ndarray, theta: float, reach: float):
        """Where a recovery leg from ``p`` (heading ``theta``) may lead to start a new route: the
        nearest point of ``clear`` beyond the legs' least spacing (pulled back towards ``p`` to
        ``reach`` if it lies further), then the points of ``planning`` on :data:`RECOVERY_RING`'s
        circles round ``p``, those most nearly ahead of the robot first."""
        import shapely
        from shapely.ops import nearest_points

        away = clear if clear.is_empty else clear.difference(shapely.Point(*p).buffer(1.1 * self.settings.min_spacing_mm))
        if not away.is_empty:
            q = np.asarray(nearest_points(shapely.Point(*p), away)[1].coords[0])
            d = float(np.hypot(*(q - p)))
            q = q if d <= reach else p + (q - p) * (reach / d)
            if shapely.contains_xy(planning, *q):
                yield q
        n, fracs = RECOVERY_RING
        ang = theta + 2 * math.pi * np.arange(n) / n
        for k in np.argsort(np.abs((ang - theta + math.pi) % (2 * math.pi) - math.pi), kind="stable"):
            for f in fracs:
                q = p + f * reach * np.array([math.cos(ang[k]), math.sin(ang[k])])
                if shapely.contains_xy(planning, *q):
                    yield q

    def turn_diameter_mm(self) -> float:
        """The diameter of the profile's tightest turn (mm): the room a robot needs to turn round."""
        radii = [c.speed / abs(c.rate) for c in self.profile.commands if abs(c.rate) > 1e-9]
        return 2 * min(radii) if radii else 0.0

    def cut_off(self, point) -> str | None:
        """Why no route can lead from ``point`` (x, y mm; in the free space) to the goal in the
        planning free space now (naming where it is cut), or None when one may."""
        import shapely

        true, planning = self.free()
        gx, gy = self.goal
        near = shapely.Point(float(point[0]), float(point[1])).buffer(self.inflate + 2 * self.settings.goal_radius_mm)
        room = shapely.unary_union([planning, near.intersection(true)])
        part = [q for q in polygon_parts(room) if q.covers(shapely.Point(gx, gy))]
        if not part:
            return f"the goal ({gx:g}, {gy:g}) mm is not in the free space now (less the half-width)"
        if not part[0].buffer(1e-6).covers(shapely.Point(float(point[0]), float(point[1]))):
            return (f"the goal's part of the free space (bounds {tuple(round(v) for v in part[0].bounds)} mm) is not "
                    f"connected to ({point[0]:.0f}, {point[1]:.0f}) mm")
        return None

    def clears(self, pose, turn: float = math.pi) -> bool:
        """Whether some command of the profile, held without noise, keeps the tracked point in the
        true free space from ``pose`` while it turns the robot by ``turn`` (rad; default half round;
        a straight command: for :data:`CLEAR_STRAIGHT_MM`): False means no command can clear the
        walls from there."""
        import shapely

        true, _ = self.free()
        x, y, th = (float(v) for v in pose)
        for c in self.profile.commands:
            if abs(c.rate) > 1e-9:
                n = max(8, int(turn / abs(c.rate) * c.speed))  # a point every mm of the arc
                a = th + np.linspace(0.0, math.copysign(turn, c.rate), n)
                rad = c.speed / c.rate
                px, py = x + rad * (np.sin(a) - math.sin(th)), y - rad * (np.cos(a) - math.cos(th))
            else:
                d = np.linspace(0.0, CLEAR_STRAIGHT_MM, int(CLEAR_STRAIGHT_MM) + 1)
                px, py = x + d * math.cos(th), y + d * math.sin(th)
            if shapely.contains_xy(true, px, py).all():
                return True
        return False

    def controller(self, start_pose, blocking: bool = False, replan: str = "on_change"):
        """A :class:`~srhc_pde.planning.replancontroller.ReplanController` flying the plan from
        ``start_pose`` ``(x_mm, y_mm, theta_rad)`` and re-planning as the module docstring says;
        ``replan`` is one of :data:`~srhc_pde.planning.replancontroller.REPLAN_MODES`."""
        from .replancontroller import ReplanController

        return ReplanController(self, start_pose, blocking, replan)


class _Stopgap:
    """A stopgap publisher called at most once; ``published``: whether it gave a leg."""

    def __init__(self, publish):
        self._publish, self.published, self._called = publish, False, False

    def __call__(self) -> None:
        if not self._called:
            self._called = True
            self.published = bool(self._publish())


def _world_polygon(mission_leg):
    """The leg's domain placed in the world (:func:`~srhc_pde.planning.planner.world_domain`), as shapely."""
    import shapely

    region = world_domain(mission_leg).region
    return shapely.Polygon(region.outer, list(region.holes))
