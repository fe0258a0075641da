"""Legs: a solved field placed in the world, and the maps between consecutive legs' frames.

A :class:`Leg` is a field in its local frame (the previous waypoint at the origin, nominal
heading +x) plus an SE(2) placement. Consecutive legs meet at a goal disc: a state that
reaches leg i's goal continues in leg i + 1's frame (:func:`to_next_frame`), and leg i's goal
data in a chained success computation are leg i + 1's values there (:func:`chained_goal`).
numpy and the standard library only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .field import Field
from .geometry import Pose

__all__ = ["Leg", "to_next_frame", "chained_goal"]


@dataclass(frozen=True)
class Leg:
    """A solved field placed in the world by ``pose`` (its local origin and heading)."""

    field: Field
    pose: Pose
    name: str = ""

    def contains(self, x: float, y: float) -> bool:
        """Whether the world point ``(x, y)`` (mm) lies in the leg's domain."""
        return bool(self.field.domain.contains(self.pose.to_local(np.array([[x, y, 0.0]]))[:, :2])[0])

    def goal_world(self) -> tuple[float, float]:
        """The goal centre in world coordinates (mm)."""
        p = self.pose.points_to_world(np.array([self.field.domain.goal.center]))[0]
        return float(p[0]), float(p[1])


def to_next_frame(leg_from: Leg, leg_to: Leg):
    """A function mapping local states ``(n, 3)`` of ``leg_from`` to local states of ``leg_to``."""
    def f(q):
        return leg_to.pose.to_local(leg_from.pose.to_world(q))
    return f


def chained_goal(leg: Leg, next_leg: Leg):
    """Goal data of ``leg``: ``next_leg``'s field (probability) at the same world states."""
    to_next = to_next_frame(leg, next_leg)

    def goal(q):
        return next_leg.field.probability(to_next(q))

    return goal
