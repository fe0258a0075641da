"""Domains of one leg: a region D (polygon with obstacle holes) and a goal disc E.

Domain files (TOML, or a 2D mesh's boundary) are read by :mod:`srhc_pde.formats.domainfile`;
this module is numpy-only: the robot rebuilds domains from their descriptions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from .errors import DomainError
from .geometry import (
    CIRCLE_TOL,
    Region,
    circle_entry,
    segment_crossing,
    self_intersections,
    signed_area,
)

__all__ = ["GoalDisc", "Domain"]


@dataclass(frozen=True)
class GoalDisc:
    """Goal set E = {|p − center| ≤ radius} (mm)."""

    center: tuple[float, float]
    radius: float

    def __post_init__(self):
        c = tuple(float(v) for v in self.center)
        if len(c) != 2 or not all(np.isfinite(c)):
            raise DomainError(f"goal center must be two finite numbers (mm), got {self.center!r}")
        r = float(self.radius)
        if not np.isfinite(r) or r <= 0:
            raise DomainError(f"goal radius must be finite and > 0 mm, got {self.radius!r}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "radius", r)

    def contains(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points in the closed disc."""
        p = np.asarray(points, float).reshape(-1, 2)
        return np.hypot(p[:, 0] - self.center[0], p[:, 1] - self.center[1]) <= self.radius

    def on_circle(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points on the goal circle to round-off (the tolerance of
        :func:`~srhc_pde.core.geometry.circle_entry`): whether they enter depends on the heading."""
        p = np.asarray(points, float).reshape(-1, 2)
        r2 = (p[:, 0] - self.center[0]) ** 2 + (p[:, 1] - self.center[1]) ** 2
        return np.abs(r2 - self.radius**2) <= CIRCLE_TOL * self.radius**2


@dataclass(frozen=True)
class Domain:
    """One leg's domain: region, goal disc and a name. Validated on construction."""

    name: str
    region: Region
    goal: GoalDisc
    source: str = field(default="", compare=False)

    def __post_init__(self):
        where = f"domain {self.name!r}" + (f" ({self.source})" if self.source else "")
        for k, loop in enumerate(self.region.loops):
            what = "outer boundary" if k == 0 else f"hole {k}"
            if len(loop) < 3:
                raise DomainError(f"{where}: {what} has {len(loop)} vertices; a polygon needs at least 3")
            if not np.all(np.isfinite(loop)):
                raise DomainError(f"{where}: {what} has non-finite vertex coordinates")
            d = loop - loop[0]
            collinear = np.linalg.matrix_rank(d, tol=1e-9 * max(1.0, float(np.abs(d).max()))) < 2
            bad = [] if collinear else self_intersections(loop)
            if collinear or (not bad and abs(signed_area(loop)) <= 1e-12 * max(1.0, np.ptp(loop) ** 2)):
                raise DomainError(f"{where}: {what} has zero area")
            if bad:
                i, j = bad[0]
                raise DomainError(
                    f"{where}: {what} intersects itself (edges {i} and {j} meet); "
                    "give a simple polygon with vertices in order"
                )
        if self.region.area <= 0:
            raise DomainError(f"{where}: the holes cover the whole region (area {self.region.area:g} mm²)")
        c = np.array([self.goal.center])
        if not self.region.contains(c)[0]:
            raise DomainError(f"{where}: goal center {self.goal.center} is not inside the domain")
        clearance = float(self.region.distance_to_boundary(c)[0])
        if clearance <= self.goal.radius:
            raise DomainError(
                f"{where}: goal disc (center {self.goal.center}, radius {self.goal.radius:g} mm) "
                f"is not inside the domain: the boundary is {clearance:g} mm from its center; "
                f"use a radius below {clearance:g} mm or move the goal"
            )

    def contains(self, points) -> np.ndarray:
        """Mask of ``(n, 2)`` points in D (open region; boundary points may go either way)."""
        return self.region.contains(points)

    def first_event(self, p0: np.ndarray, p1: np.ndarray, goal: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The first boundary event on each segment ``p0 → p1`` (``(n, 2)`` each).

        Returns ``(t, into_goal)``: the fraction of the way along the segment where it first
        crosses a wall or (with ``goal``) enters the goal disc (inf where it does neither), and
        whether that event is the goal. The one boundary-event search of the scheme, the
        boundary-aware evaluation and the Monte Carlo.
        """
        t_wall = segment_crossing(p0, p1, self.region.edges)
        if not goal:
            return t_wall, np.zeros(len(t_wall), dtype=bool)
        t_goal = circle_entry(p0, p1, self.goal.center, self.goal.radius)
        into_goal = np.isfinite(t_goal) & (t_goal <= t_wall)
        return np.where(into_goal, t_goal, t_wall), into_goal

    def to_toml(self, comment: str = "") -> str:
        """The domain as a domain file (polygon form) that :func:`load_domain` reads back."""
        def loop(v):
            return "[" + ", ".join(f"[{x!r}, {y!r}]" for x, y in np.asarray(v, float).tolist()) + "]"

        lines = ([f"# {comment}"] if comment else []) + [f"name = {json.dumps(self.name)}", "", "[boundary]",
                                                          f"polygon = {loop(self.region.outer)}"]
        if self.region.holes:
            lines.append("holes = [" + ", ".join(loop(h) for h in self.region.holes) + "]")
        cx, cy = self.goal.center
        lines += ["", "[goal]", f"center = [{float(cx)!r}, {float(cy)!r}]", f"radius = {float(self.goal.radius)!r}"]
        return "\n".join(lines) + "\n"

    def mirrored_y(self, name: str | None = None) -> "Domain":
        """The domain reflected in the x axis: the left turn becomes the right turn."""
        cx, cy = self.goal.center
        return Domain(name or f"{self.name}-mirrored", self.region.mirrored_y(), GoalDisc((cx, -cy), self.goal.radius))

    def digest(self) -> str:
        """Hash of the geometry (region and goal), for caches and field metadata."""
        import hashlib

        g = f"{self.goal.center[0]:.9f},{self.goal.center[1]:.9f},{self.goal.radius:.9f}"
        return hashlib.sha256((self.region.digest() + g).encode()).hexdigest()[:16]

    def describe(self) -> dict:
        """JSON-able description."""
        return {
            "name": self.name,
            "outer": self.region.outer.tolist(),
            "holes": [h.tolist() for h in self.region.holes],
            "goal_center": list(self.goal.center),
            "goal_radius": self.goal.radius,
            "digest": self.digest(),
        }

    @classmethod
    def from_description(cls, d: dict) -> "Domain":
        """Inverse of :meth:`describe`."""
        return cls(d["name"], Region(np.array(d["outer"]), tuple(np.array(h) for h in d["holes"])),
                   GoalDisc(tuple(d["goal_center"]), d["goal_radius"]))
