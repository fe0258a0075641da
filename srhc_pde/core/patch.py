"""Goal patches: g on a finer grid around the goal disc, for the probabilities near it.

Near the goal disc g changes from the goal's value to the miss probability across the tangent
lines from the robot to the disc within a fraction of a millimetre. At the default resolution
(h = 1 mm) the chain's sideways numerical spread smears that layer and the bilinear evaluation
between 1 mm nodes cannot follow it: errors up to 0.04–0.095 at states 2–15 mm from the disc's
edge, first order in h (README, "Known limits"). A goal patch solves the same equation with the
same scheme on a finer grid over P = D ∩ S, S the disc of radius R + ``margin`` around the goal
(a regular 16-gon inside it; P the part of D ∩ S that holds the goal). Where the chain leaves P
through S's edge it takes the enclosing field's value there; at D's walls, 0. Values flow from
downstream, so the patch's error at a state is its own scheme error plus the enclosing field's
error where its paths leave S, weighted by how likely they are to get there — small once the
margin keeps S's edge away from the goal's sharp layers (measured: with the default noise, paths
heading out of S rarely come back, and the patch is about as accurate with 0 on S's edge).

:meth:`srhc_pde.core.field.Field.probability` then reads g from the patch at states in P farther than
``guard`` inside S's edge (:func:`covered`), and from the enclosing grid elsewhere. The patch
refines g only: ω*, the controller and the robot's bundles use the enclosing field, so what is
simulated is what flies.

This module holds the spec and the coverage rule (numpy-only, read with every field file); the
patch's region and edge data are built by :mod:`srhc_pde.numerics.goalpatch` (shapely).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .domain import Domain
from .errors import ArgumentError

__all__ = ["GoalPatch", "covered", "SIDES"]

#: Sides of the polygon S, its vertices on the circle (its chords cut at most 1.9 % of the radius;
#: measured: the same near-goal errors as with 64 sides, 3 % fewer unknowns, and 4x fewer edges
#: for the boundary-crossing searches, which took 40 % of the patch's assembly with 64).
SIDES = 16


@dataclass(frozen=True)
class GoalPatch:
    """A finer grid around the goal disc (:mod:`srhc_pde.core.patch`).

    Attributes
    ----------
    h : float
        Grid spacing of the patch, mm; finer than the enclosing field's.
    margin : float
        How far the patch reaches beyond the goal's edge, mm (default 20: it then answers for
        the states up to about 18 mm from the goal's edge at the default resolution; measured in
        ``validation/near_goal_check.py``).
    n_theta : int, optional
        Headings of the patch (default: the enclosing field's).
    """

    h: float
    margin: float = 20.0
    n_theta: int | None = None

    def __post_init__(self):
        for what in ("h", "margin"):
            v = getattr(self, what)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not np.isfinite(v) or v <= 0:
                raise ArgumentError(f"goal patch {what} must be a finite number of mm > 0, got {v!r}")
            object.__setattr__(self, what, float(v))

    def describe(self) -> dict:
        """JSON-able description (``h``, ``margin``, ``n_theta``)."""
        return {"h": self.h, "margin": self.margin, "n_theta": self.n_theta}

    @classmethod
    def from_description(cls, d: dict) -> "GoalPatch":
        """Inverse of :meth:`describe`."""
        return cls(d["h"], d["margin"], d.get("n_theta"))

    def radius(self, domain: Domain) -> float:
        """The radius of S (the goal radius + margin) for ``domain``, mm."""
        return domain.goal.radius + self.margin


def covered(points: np.ndarray, patch, spec: GoalPatch, guard: float) -> np.ndarray:
    """Mask of ``(n, 2)`` points the patch field ``patch`` answers for: in its domain and more
    than ``guard`` mm inside S's edge."""
    (cx, cy), inscribed = patch.domain.goal.center, spec.radius(patch.domain) * np.cos(np.pi / SIDES)
    p = np.asarray(points, float).reshape(-1, 2)
    inner = np.hypot(p[:, 0] - cx, p[:, 1] - cy) < inscribed - guard
    inner[inner] = patch.domain.contains(p[inner])
    return inner
