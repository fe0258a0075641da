"""A deterministic baseline: pure pursuit through the same waypoints with the same command table.

At each pose the robot aims at the current goal centre: with α the bearing of the goal
relative to the heading and L its distance, pure pursuit asks for the curvature 2 sin α / L,
i.e. ω = 2 v sin α / L, which the robot profile quantizes exactly like ω*. Legs switch when the
pose enters the current goal disc. numpy and the standard library only.
"""

from __future__ import annotations

import numpy as np

from .controller import SwitchingController

__all__ = ["PurePursuitController"]


class PurePursuitController(SwitchingController):
    """Pure pursuit of each leg's goal centre; same interface as :class:`SwitchingController`.

    Parameters
    ----------
    legs : sequence of :class:`~srhc_pde.core.legs.Leg`
        Only the domains, goals and placements are used (ω* is never evaluated).
    profile : RobotProfile
    v : float
        Nominal speed (mm/s) in ω = 2 v sin α / L.
    """

    def __init__(self, legs, profile, v: float = 20.0):
        self.v = float(v)
        super().__init__(legs, profile)

    def _omega_local(self, leg: int, q: np.ndarray) -> np.ndarray:
        cx, cy = self.legs[leg].field.domain.goal.center
        dx, dy = cx - q[:, 0], cy - q[:, 1]
        alpha = np.arctan2(dy, dx) - q[:, 2]
        return 2.0 * self.v * np.sin(alpha) / np.maximum(np.hypot(dx, dy), 1e-9)

    def _command(self, leg: int, xl: float, yl: float, tl: float) -> tuple[float, int]:
        omega = float(self._omega_local(leg, np.array([[xl, yl, tl]]))[0])
        return omega, self.profile.quantize_one(omega)

    def command_indices(self, leg: int, q_local: np.ndarray) -> np.ndarray:
        q = np.asarray(q_local, float).reshape(-1, 3)
        idx = self.profile.quantize(self._omega_local(leg, q))
        idx[~self.legs[leg].field.domain.contains(q[:, :2])] = -1
        return idx
