"""The switching stochastic receding horizon controller (DESIGN §6).

numpy and the standard library only: the same code runs in simulation, in validation and on
the robot. A :class:`Leg` is a solved field in its local frame plus an SE(2) placement in the
world. On each pose the controller maps the world pose into the current leg's frame,
interpolates ω*, quantizes it with the robot profile, and switches to the next leg when the
pose is inside the current goal disc. After the last goal it returns Stop with ``done``. Legs
whose field carries a best policy (``mode="max_success"``) take that policy's command instead
of quantizing ω*.

It never raises in the control loop and never runs blind: a non-finite pose, a pose outside
the current leg's domain, or time going backwards give Stop with a ``reason``; the next valid
pose resumes control (reaching the final goal is the only state that stays stopped).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from .commands import STOP, RobotProfile
from .errors import ArgumentError, SrhcError
from .feedback import command_indices
from .field import Field
from .grid import INTERIOR

__all__ = ["Command", "SwitchingController", "MODES"]

#: What a mission's controller flies: the quantized ω* of each leg's field, or the best policy over
#: the profile's commands (chained over the legs).
MODES = ("omega", "max_success")


@dataclass(frozen=True)
class Command:
    """What the controller asks of the robot for one pose.

    Attributes
    ----------
    name : str
        Command name from the profile, or ``"Stop"``.
    gains : (int, int)
        ``(left, right)`` motor gains.
    omega : float
        Requested ω* (rad/s); NaN when stopped for a fault.
    rate, speed : float
        Angular rate (rad/s) and speed (mm/s) the profile says the robot achieves.
    leg : int
        Index of the current leg.
    done : bool
        The final goal has been reached.
    reason : str
        Why the command is Stop (empty otherwise).
    index : int
        Command index in the profile, -1 for Stop.
    replan_s : float
        Seconds this step spent re-planning (a :class:`~srhc_pde.planning.replanner.Replanner`'s
        blocking controller; 0.0 when none ran), so that a simulator can charge it as time
        standing still.
    """

    name: str
    gains: tuple
    omega: float
    rate: float
    speed: float
    leg: int
    done: bool = False
    reason: str = ""
    index: int = -1
    replan_s: float = 0.0


class _FastField:
    """Scalar evaluation of one leg's field without numpy call overhead."""

    def __init__(self, field: Field):
        gr = field.grid
        self.field = field
        self.cell = gr.cell
        self.nt = gr.n_theta
        # node values in the field's own dtype (float16 from a bundle), so that this scalar path
        # and the vectorized Field.omega (Monte Carlo of the mission) give the same ω*;
        # ndarray.item(i, j, k) returns a Python float without creating numpy scalars
        dtype = np.float16 if field.omega_nodes.dtype == np.float16 else np.float64
        self.omega = np.asarray(field.omega_nodes, dtype=dtype).item
        # cells with a wall or goal corner: evaluated boundary-aware by Field.omega, as in simulation
        interior = field.labels == INTERIOR
        edge = ~(interior[:-1, :-1] & interior[1:, :-1] & interior[:-1, 1:] & interior[1:, 1:])
        self.edge_cell = edge.astype(np.int8).item
        self._near = field.omega_near_boundary if field.constant_sigma is not None else field.omega
        self.has_policy = field.policy is not None
        d = field.domain
        self.loops = [[(float(a), float(b)) for a, b in loop] for loop in d.region.loops]
        self.cx, self.cy = d.goal.center
        self.r2 = d.goal.radius**2

    def inside(self, x: float, y: float) -> bool:
        inside = False
        for k, loop in enumerate(self.loops):
            c = False
            n = len(loop)
            x0, y0 = loop[-1]
            for i in range(n):
                x1, y1 = loop[i]
                if (y1 > y) != (y0 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
                    c = not c
                x0, y0 = x1, y1
            if k == 0:
                inside = c
            elif c:
                return False
        return inside

    def in_goal(self, x: float, y: float) -> bool:
        return (x - self.cx) ** 2 + (y - self.cy) ** 2 <= self.r2

    def omega_at(self, x: float, y: float, th: float) -> float:
        i, j, k, tx, ty, tt = self.cell(x, y, th)
        if self.edge_cell(i, j):
            # the caller has checked the state is inside D and outside the goal
            near = float(self._near(np.array([[x, y, th]]))[0])
            if near == near:
                return near
            # NaN: the look-ahead reached g a bundle does not keep (far from the boundary, at a
            # heading nearly along a lattice line): the node interpolation below instead
        k1 = (k + 1) % self.nt
        w = self.omega
        out = 0.0
        # the same operations in the same order as Grid.interpolate: the same ω* to the last bit
        for ii, wx in ((i, 1.0 - tx), (i + 1, tx)):
            for jj, wy in ((j, 1.0 - ty), (j + 1, ty)):
                wxy = wx * wy
                out += wxy * (1.0 - tt) * w(ii, jj, k)
                out += wxy * tt * w(ii, jj, k1)
        return out


class SwitchingController:
    """Switch between leg controllers as the robot enters each goal disc.

    Parameters
    ----------
    legs : sequence of :class:`~srhc_pde.core.legs.Leg`
    profile : RobotProfile
    """

    def __init__(self, legs, profile: RobotProfile):
        # a bundle's legs decode their fields on first use: the next leg is then prepared on a
        # background thread while the current one flies, and a step never waits for a decode
        self._background = bool(getattr(legs, "decodes_on_use", False))
        self.legs = tuple(legs)
        if not self.legs:
            raise ArgumentError("a controller needs at least one leg")
        self.profile = profile
        self._fast: dict[int, _FastField] = {}
        self._ready: dict[int, "_FastField | SrhcError"] = {}  # filled by the preparing threads
        self._preparing: dict[int, threading.Thread] = {}
        self._trig = [(math.cos(leg.pose.phi), math.sin(leg.pose.phi)) for leg in self.legs]
        self.reset()

    def _fast_for(self, leg: int) -> _FastField | None:
        """The scalar evaluator of ``leg`` (only the current one kept, so a bundle can free the legs
        behind); None while a background decode of it is still running. With background legs the
        next leg's preparation starts when ``leg`` becomes current."""
        fast = self._fast.get(leg)
        if fast is not None:
            return fast
        if not self._background:
            fast = _FastField(self.legs[leg].field)
        else:
            got = self._ready.get(leg)
            if got is None:
                self._prepare(leg)
                return None
            if isinstance(got, SrhcError):
                raise got
            fast = self._ready.pop(leg)
        self._fast = {leg: fast}
        if self._background:
            self._prepare(leg + 1)
        return fast

    def _prepare(self, leg: int) -> None:
        """Decode ``leg``'s field and build its evaluator on a background thread (once)."""
        if not 0 <= leg < len(self.legs) or leg in self._ready or leg in self._preparing:
            return

        def work():
            try:
                result = _FastField(self.legs[leg].field)
            except SrhcError as exc:  # reported when the leg is reached
                result = exc
            self._ready[leg] = result
            self._preparing.pop(leg, None)

        t = threading.Thread(target=work, daemon=True, name=f"srhc-leg-{leg}")
        self._preparing[leg] = t
        t.start()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """Wait for the current leg's field (a background decode); True when it can be flown (or
        reported as unusable by :meth:`step`). Start-up and :meth:`reset` wait; control steps never do."""
        t = self._preparing.get(self.leg)
        if t is not None:
            t.join(timeout)
        return self.leg in self._fast or self.leg in self._ready or not self._background

    def reset(self, leg: int = 0) -> None:
        """Start again from ``leg`` (waiting for its field, so the first step can command it)."""
        self.leg = leg
        self.done = False
        self.last_t = -math.inf
        try:
            if self._fast_for(leg) is None:
                self.wait_ready()
                self._fast_for(leg)
        except SrhcError:
            pass  # step() reports it

    def restart_clock(self) -> None:
        """Forget the last pose time (the pose clock was restarted); the leg and progress stay."""
        self.last_t = -math.inf

    def stop_command(self, reason: str, omega: float = math.nan, done: bool = False) -> Command:
        """Stop on the current leg, with ``reason`` (``done``: the mission is complete)."""
        return Command(STOP, self.profile.stop_gains, omega, 0.0, 0.0, self.leg, done, reason, -1)

    def _local(self, leg: int, x: float, y: float, theta: float):
        p = self.legs[leg].pose
        c, s = self._trig[leg]
        dx, dy = x - p.x, y - p.y
        return c * dx + s * dy, -s * dx + c * dy, theta - p.phi

    def step(self, x: float, y: float, theta: float, t: float) -> Command:
        """The command for the pose ``(x mm, y mm, θ rad)`` observed at time ``t`` (s). Never raises."""
        try:
            x, y, theta, t = float(x), float(y), float(theta), float(t)
        except (TypeError, ValueError):
            return self.stop_command("pose is not numeric")
        if self.done:
            return self.stop_command("final goal reached", omega=0.0, done=True)
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(theta) and math.isfinite(t)):
            return self.stop_command("pose or time is not finite")
        if t < self.last_t:
            return self.stop_command(f"time went backwards ({t:g} s after {self.last_t:g} s)")
        self.last_t = t
        while True:
            xl, yl, tl = self._local(self.leg, x, y, theta)
            try:
                fast = self._fast_for(self.leg)
            except SrhcError as exc:  # a bundle leg that cannot be read (corrupted late): stay stopped
                return self.stop_command(f"leg {self.leg} cannot be used: {exc}")
            if fast is None:  # decoded in the background: Stop now rather than wait for it
                return self.stop_command(f"leg {self.leg}'s field is still being decoded")
            if not fast.in_goal(xl, yl):
                break
            if self.leg + 1 == len(self.legs):
                self.done = True
                return self.stop_command("final goal reached", omega=0.0, done=True)
            self.leg += 1
        if not fast.inside(xl, yl):
            return self.stop_command(f"pose ({x:.1f}, {y:.1f}) mm is outside the domain of leg {self.leg}")
        omega, idx = self._command(self.leg, xl, yl, tl)
        if idx < 0:
            return self.stop_command("omega* is not finite here")
        c = self.profile.commands[idx]
        return Command(c.name, c.gains, omega, c.rate, c.speed, self.leg, False, "", idx)

    def _command(self, leg: int, xl: float, yl: float, tl: float) -> tuple[float, int]:
        """``(requested ω, command index)`` at a local state of ``leg`` inside D, outside its goal."""
        fast = self._fast_for(leg)
        if fast.has_policy:  # max-success mode: the best policy's command, never blended
            idx = int(fast.field.command(np.array([[xl, yl, tl]]))[0])
            return (self.profile.commands[idx].rate if idx >= 0 else math.nan), idx
        omega = fast.omega_at(xl, yl, tl)
        return omega, self.profile.quantize_one(omega)

    def command_indices(self, leg: int, q_local: np.ndarray) -> np.ndarray:
        """Vectorized :meth:`step` for states of one leg: command index at local states ``(n, 3)``
        (-1 outside D); the same commands as :meth:`step` gives one pose at a time."""
        return command_indices(self.legs[leg].field, self.profile, q_local)

    @classmethod
    def from_mission(cls, mission, cache_dir=None, progress=None, mode: str | None = None) -> "SwitchingController":
        """Build the controller of a mission, solving its fields or loading them from the cache.

        ``mode`` (default: the mission's): ``"omega"``, the quantized ω*, or ``"max_success"``, the
        best policy over the profile's commands (chained over the legs, :mod:`srhc_pde.numerics.policy`).
        The mission layer provides the legs (:meth:`Mission.controller_legs
        <srhc_pde.missions.mission.Mission.controller_legs>`), so this numpy-only module needs no
        solver to build a controller from a mission object.
        """
        return cls(mission.controller_legs(cache_dir=cache_dir, progress=progress, mode=mode), mission.profile)
