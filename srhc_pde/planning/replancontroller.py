"""The re-planning controller: flies a :class:`~srhc_pde.planning.replanner.Replanner`'s plan and
re-plans in flight (the rules are the replanner module's docstring).

It steps like :class:`~srhc_pde.core.controller.SwitchingController` (a new one for each plan it
adopts) and never raises in the control loop. Blocking, a re-plan runs inside ``step`` and its
seconds are the command's ``replan_s``; otherwise on one background thread, the plan adopted with
the arena version it was made for (so a change during the re-plan is checked again).
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace

import numpy as np

from ..core.controller import Command, SwitchingController
from ..core.errors import ArgumentError, SrhcError
from .arena import ArenaError

__all__ = ["ReplanController", "REPLAN_MODES"]

#: When the controller re-plans the rest of the route at a waypoint.
REPLAN_MODES = ("on_change", "every_waypoint")


class ReplanController:
    """Flies a :class:`Replanner`'s plan and re-plans in flight (see the module docstring).

    ``step(x, y, theta, t) -> Command`` and ``reset()`` as
    :class:`~srhc_pde.core.controller.SwitchingController`. ``legs`` is the current plan and
    ``leg`` the index flown in it; ``replans`` counts the re-plans that changed the plan;
    ``events`` lists ``(t, what)`` for switches, exits, re-plans and stops; ``ended`` says why a
    run ended without reaching the goal ("" while it goes on): a pose from which no command
    clears the walls. Without a route to the goal (a change cut it off) the controller Stops with
    "no route: …" until a later change of the arena, then re-plans from the pose.
    """

    def __init__(self, replanner, start_pose, blocking: bool = False, replan: str = "on_change"):
        if replan not in REPLAN_MODES:
            raise ArgumentError(f"replan must be one of {', '.join(REPLAN_MODES)}, got {replan!r}")
        self.replanner = replanner
        self.start_pose = tuple(float(v) for v in start_pose)
        self.blocking = bool(blocking)
        self.replan = replan
        self.profile = replanner.profile
        self._pool = None if self.blocking else ThreadPoolExecutor(1, thread_name_prefix="srhc-replan")
        self._initial = None
        self.reset()

    # -- state ----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the plan made for the start pose and the arena as it is now."""
        r = self.replanner
        version = r.version
        if self._initial is None or self._initial[0] != version:
            self._initial = (version, r.plan(self.start_pose))
        self._set_plan(self._initial[1], version)
        self.done = False
        self.ended = ""
        self.last_t = -math.inf
        self.replans = 0
        self.events: list[tuple[float, str]] = []
        self._pending = None  # (kind, origin leg, future, arena version, first new leg) of a background re-plan
        self._partial = None  # None, or whether the robot reached the goal of a partial plan's only leg
        self._ready_rest = None  # (origin leg, plan, arena version) computed in the background, for the waypoint
        self._wait_free = False  # the pose was not free: re-plan from it once it is
        self._no_route = None  # (arena version, reason) while no route leads to the goal

    def _set_plan(self, legs: list, version: int, partial: bool = False) -> None:
        """Fly ``legs`` from the first; ``partial``: the first new leg of a re-plan whose other legs
        are still being solved (flown meanwhile; Stop at its goal until they come)."""
        self._partial = False if partial else None
        self.legs = list(legs)
        self._ctrl = SwitchingController([p.leg for p in self.legs], self.profile)
        self._version = version
        self._changed = False  # the arena changed since this plan was made
        self._invalid: set[int] = set()  # legs an arena change reached

    @property
    def leg(self) -> int:
        return self._ctrl.leg

    @property
    def partial(self) -> bool:
        """Whether :attr:`legs` is the first new leg of a re-plan whose later legs are still solving
        (its goal is not the final goal: the controller Stops there until they come)."""
        return self._partial is not None

    @property
    def replanning(self) -> bool:
        """Whether a background re-plan is running (always False when blocking)."""
        return self._pending is not None

    @property
    def replan_ready(self) -> bool:
        """Whether the next step takes something from a background re-plan: its result, or the first
        new leg of a recovery still solving the others. (The station then steps the robot's last pose
        again at once, instead of waiting for its next pose.)"""
        p = self._pending
        if p is None or self.done or self.ended or self._no_route is not None:  # the step would not take it
            return False
        return p[2].done() or (p[0] == "pose" and bool(p[4]))

    @property
    def upcoming(self):
        """``(i, legs)``: the rest of the route re-planned in the background from the goal of
        ``legs[i]``, to be flown from that waypoint on (None when there is none)."""
        ready = self._ready_rest
        return ready[:2] if ready is not None and not isinstance(ready[1], str) else None

    @property
    def invalidated(self) -> set:
        """Indices in :attr:`legs` of legs an arena change reached."""
        return set(self._invalid)

    def _stop(self, reason: str, replan_s: float = 0.0, done: bool = False) -> Command:
        c = self._ctrl.stop_command(reason, omega=0.0 if done else math.nan, done=done)
        return replace(c, replan_s=replan_s)

    def _end(self, t: float, why: str, replan_s: float) -> Command:
        self.ended = why
        self.events.append((t, why))
        return self._stop(why, replan_s)

    # -- re-planning ----------------------------------------------------------------------------
    def _submit(self, kind: str, origin: int, work) -> None:
        """Start a background re-plan ``work(first)`` (one at a time), remembering the arena version it
        plans for; ``first`` keeps the first new leg the re-plan publishes while it solves the others."""
        if self._pending is None:
            box: list = []
            fut = self._pool.submit(_guarded, lambda: work(box.append))
            self._pending = (kind, origin, fut, self.replanner.version, box)

    def _adopt(self, result, t: float, what: str, version: int) -> str | None:
        """Fly ``result`` from its first leg (counted as a re-plan unless it is the old rest);
        the error's message if the re-plan failed."""
        if isinstance(result, str):
            return result
        old_rest = len(result) <= len(self.legs) and all(a is b for a, b in zip(result, self.legs[-len(result):]))
        self._set_plan(result, version)
        if not old_rest:
            self.replans += 1
            self.events.append((t, what))
        return None

    def _recover(self, x, y, theta, t, version, result, spent) -> Command | None:
        """Adopt a recovery plan; a Stop that ends the run when there is none, or when no command
        can clear the walls from the pose."""
        if not self.replanner.clears((x, y, theta)):
            return self._end(t, f"no command can clear the walls from ({x:.1f}, {y:.1f}) mm heading "
                                f"{math.degrees(theta):.0f} deg", spent())
        err = self._adopt(result, t, f"recovery from ({x:.1f}, {y:.1f}) mm", version)
        if err is not None:
            return self._wait(t, err, version, spent())
        return None

    def _first_leg(self, x, y, theta, t, spent) -> tuple[Command | None, bool]:
        """Fly the first new leg of a background re-plan while it solves the others: a recovery's
        at once (the robot is standing still), a re-planned rest's when the robot waits at its
        waypoint on an invalidated leg and is on the new leg's domain. ``(stop, adopted)``: a Stop
        that ends the run (no command clears the walls), and whether the leg was adopted."""
        kind, origin, fut, planned_for, box = self._pending
        head = box[0]
        if kind == "rest":
            if not (origin == self.leg - 1 and self.leg in self._invalid):
                return None, False
            if not head.leg.contains(x, y):
                return None, False
        elif kind != "pose":
            return None, False
        if kind == "pose" and not self.replanner.clears((x, y, theta)):
            self._pending = None
            return self._end(t, f"no command can clear the walls from ({x:.1f}, {y:.1f}) mm heading "
                                f"{math.degrees(theta):.0f} deg", spent()), False
        what = f"recovery from ({x:.1f}, {y:.1f}) mm" if kind == "pose" else f"re-planned the rest from waypoint {origin}"
        self._set_plan([head], planned_for, partial=True)
        self.replans += 1
        self.events.append((t, f"{what}: its first leg, the others still solving"))
        self._pending = ("rest of a partial plan", 0, fut, planned_for, box)
        return None, True

    def _complete(self, result, version: int) -> str | None:
        """Extend the partial plan being flown with the whole re-plan (its first leg is that plan's);
        the error's message if the re-plan failed."""
        if isinstance(result, str):
            return result
        leg = self.leg + (1 if self._partial else 0)
        self._set_plan(result, version)
        self._ctrl.leg = min(leg, len(self.legs) - 1)
        return None

    def _wait(self, t: float, err: str, version: int, replan_s: float) -> Command:
        """Stop for want of a route, until the arena changes again (a later change may reopen it)."""
        self._no_route = (version, f"no route: {err}")
        self.events.append((t, self._no_route[1]))
        return self._stop(self._no_route[1], replan_s)

    # -- control --------------------------------------------------------------------------------
    def step(self, x: float, y: float, theta: float, t: float) -> Command:
        """The command for the pose ``(x mm, y mm, θ rad)`` at time ``t`` (s). Never raises."""
        t0 = time.perf_counter()
        self._ran = False  # a blocking re-plan ran in this step

        def spent():
            return time.perf_counter() - t0 if self._ran else 0.0

        try:
            x, y, theta, t = float(x), float(y), float(theta), float(t)
        except (TypeError, ValueError):
            return self._stop("pose is not numeric")
        try:
            return self._step(x, y, theta, t, spent)
        except SrhcError as exc:  # never raise in the control loop
            return self._stop(f"re-planning failed: {exc}", spent())

    def _step(self, x, y, theta, t, spent) -> Command:
        if self.done:
            return self._stop("final goal reached", done=True)
        if self.ended:
            return self._stop(self.ended)
        if self._no_route is not None:  # waiting for a change that reopens a route
            if self._no_route[0] == self.replanner.version:
                return self._stop(self._no_route[1])
            self._no_route, self._wait_free = None, True  # then re-plan from the pose
        if not all(math.isfinite(v) for v in (x, y, theta, t)):
            return self._stop("pose or time is not finite")
        if t < self.last_t:
            return self._stop(f"time went backwards ({t:g} s after {self.last_t:g} s)")
        self.last_t = t
        r = self.replanner
        version = r.version
        need_pose = self._wait_free and r.in_free_space(x, y)
        if version != self._version:  # the arena changed: which legs did it reach?
            blocked = r.blocked_since(self._version)
            self._version, self._changed = version, True
            if blocked is not None:
                for k in range(self.leg, len(self.legs)):
                    if self.legs[k].world.intersection(blocked).area > 1e-6:
                        self._invalid.add(k)
            cut = r.cut_off((x, y)) if r.in_free_space(x, y) else None
            if cut is not None:
                return self._wait(t, cut, version, 0.0)
            if self.leg in self._invalid:
                need_pose = True
                self.events.append((t, f"an arena change reached leg {self.leg}, the one being flown"))
            elif not self.blocking:  # the later legs re-planned while the robot flies on
                self._submit("rest", self.leg, lambda first, legs=self.legs, i=self.leg: r.rest(legs, i, first))
        if self._pending is not None and not self._pending[2].done() and self._pending[4]:
            stop, adopted = self._first_leg(x, y, theta, t, spent)  # the first new leg of a re-plan still solving
            if stop is not None:
                return stop
            need_pose = need_pose and not adopted
        if self._pending is not None and self._pending[2].done():
            # a plan is adopted with the arena version it was made for: later changes are checked against it
            kind, origin, fut, planned_for, _ = self._pending
            self._pending = None
            if kind == "rest of a partial plan":
                err = self._complete(fut.result(), planned_for)
                if err is not None:
                    return self._wait(t, err, planned_for, spent())
            elif kind == "pose":
                stop = self._recover(x, y, theta, t, planned_for, fut.result(), spent)
                if stop is not None:
                    return stop
                need_pose = False
            elif origin == self.leg:
                self._ready_rest = (origin, fut.result(), planned_for)
            elif origin == self.leg - 1 and not isinstance(fut.result(), str):
                first = fut.result()[0].leg  # the robot has passed the waypoint: adopt it if it is on its leg
                if first.contains(x, y):
                    self._adopt(fut.result(), t, f"re-planned the rest from waypoint {origin}", planned_for)
        if not r.in_free_space(x, y):
            self._wait_free = True
            ob = r.covering_obstacle(x, y)
            if ob is not None:
                return self._stop(f"obstacle {ob!r} covers the robot at ({x:.1f}, {y:.1f}) mm: waiting for it to "
                                  "be removed", spent())
            return self._stop(f"pose ({x:.1f}, {y:.1f}) mm is inside a wall or obstacle", spent())
        self._wait_free = False
        if self._pending is not None and self._pending[0] == "pose":
            return self._stop(f"re-planning from ({x:.1f}, {y:.1f}) mm")
        i = self.leg
        cur = self.legs[i].leg
        q = cur.pose.to_local(np.array([[x, y, theta]]))
        dom = cur.field.domain
        if not need_pose and not dom.goal.contains(q[:, :2])[0] and not dom.contains(q[:, :2])[0]:
            if i + 1 < len(self.legs) and i + 1 not in self._invalid:
                nxt = self.legs[i + 1].leg
                if nxt.contains(x, y):
                    self._ctrl.leg = i + 1  # leaving into the next leg's domain is a switch, not a re-plan
                    self.events.append((t, f"left leg {i} into leg {i + 1}'s domain"))
                    return self._fly(x, y, theta, t, spent)
            self.events.append((t, f"left leg {i}'s domain at ({x:.1f}, {y:.1f}) mm"))
            need_pose = True
        if need_pose:
            legs, pose, invalid = self.legs, (x, y, theta), tuple(self._invalid)
            if self.blocking:
                self._ran = True
                stop = self._recover(x, y, theta, t, version, _guarded(lambda: r.recovery(pose, legs, i, invalid)),
                                     spent)
                if stop is not None:
                    return stop
            else:
                self._pending = None  # a recovery replaces any pending re-plan of the rest
                self._ready_rest = None
                self._submit("pose", i, lambda first: r.recovery(pose, legs, i, invalid, first))
                return self._stop(f"re-planning from ({x:.1f}, {y:.1f}) mm")
        return self._fly(x, y, theta, t, spent)

    def _fly(self, x, y, theta, t, spent) -> Command:
        before = self.leg
        cmd = self._ctrl.step(x, y, theta, t)
        if cmd.done and self._partial is not None:  # the first new leg flown: its followers are not solved yet
            self._partial = True
            return self._stop("waiting for the rest of the re-planned route", spent())
        if cmd.done:
            self.done = True
            self.events.append((t, "final goal reached"))
            return replace(cmd, replan_s=spent())
        if cmd.leg > before:  # waypoints reached: the receding horizon
            i = cmd.leg - 1
            self.events.append((t, f"waypoint {i} reached"))
            r, version = self.replanner, self.replanner.version
            wanted = self.replan == "every_waypoint" or self._changed
            result = None
            if self._ready_rest is not None and self._ready_rest[0] == i:
                _, result, version = self._ready_rest
            elif wanted and self.blocking:
                self._ran = True
                result = _guarded(lambda: r.rest(self.legs, i))
            elif wanted:
                self._submit("rest", i, lambda first, legs=self.legs: r.rest(legs, i, first))
            self._ready_rest = None
            if result is not None:
                err = self._adopt(result, t, f"re-planned the rest from waypoint {i}", version)
                if err is not None:
                    return self._wait(t, err, version, spent())
                cmd = self._ctrl.step(x, y, theta, t)
        if self.leg in self._invalid:  # only while a background re-plan is on its way
            return self._stop(f"leg {self.leg} was invalidated by an arena change: waiting for the re-planned route",
                              spent())
        return replace(cmd, replan_s=spent())


def _guarded(work):
    """``work()``, or the message of the ArenaError (PlanError) it raised: no route is an answer."""
    try:
        return work()
    except ArenaError as exc:
        return str(exc)
