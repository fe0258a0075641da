"""What a field commands: the robot-profile command index at nodes and at states.

A field of g commands the quantized ω* (:meth:`RobotProfile.quantize` of :meth:`Field.omega`); a
best-policy field its policy's command (:meth:`Field.command`). :func:`command_indices` is the
one place that rule lives: the switching controller's vectorized path, the Monte Carlo
feedback (:class:`CommandFeedback`) and the closed-loop solves use it. numpy only.
"""

from __future__ import annotations

import numpy as np

__all__ = ["node_commands", "command_indices", "applied_commands", "CommandFeedback"]


def node_commands(field, profile) -> np.ndarray:
    """Command index at every node ``(nx, ny, nθ)``: the policy of a best-policy field, else the
    quantized ω* at the node (-1 where undefined)."""
    if field.policy is not None:
        return np.asarray(field.policy, dtype=np.int64)
    return profile.quantize(field.omega_nodes)


def command_indices(field, profile, q) -> np.ndarray:
    """Command index at local states ``q (n, 3)`` (-1 outside D or where ω* is undefined)."""
    if field.policy is not None:
        return field.command(q)
    return profile.quantize(field.omega(q))


def applied_commands(field, profile, q) -> np.ndarray:
    """The command index the controller applies at local states ``q (n, 3)``: :func:`command_indices`,
    with the profile's neutral command where that is undefined."""
    idx = command_indices(field, profile, q)
    return np.where(idx < 0, profile.neutral, idx)


class CommandFeedback:
    """Picklable feedback for :func:`~srhc_pde.montecarlo.hit_probability_mc`: the command a field
    gives at the state (:func:`command_indices`) → its achieved (rate, speed); the profile's
    neutral command where undefined."""

    def __init__(self, field, profile):
        self.field, self.profile = field, profile
        self.rates, self.speeds = profile.rates, profile.speeds

    def __call__(self, q):
        idx = applied_commands(self.field, self.profile, q)
        return self.rates[idx], self.speeds[idx]
