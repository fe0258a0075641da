"""Binomial statistics of Monte Carlo estimates: Wilson score intervals and the result of a
hit-probability estimate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["wilson_interval", "MonteCarloResult"]


def wilson_interval(hits, n, confidence: float = 0.95):
    """Wilson score interval for a binomial proportion; returns ``(low, high)`` arrays."""
    from statistics import NormalDist

    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    hits, n = np.asarray(hits, float), np.asarray(n, float)
    p = hits / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    return np.clip(np.minimum(centre - half, p), 0, 1), np.clip(np.maximum(centre + half, p), 0, 1)


@dataclass(frozen=True)
class MonteCarloResult:
    """Hit-probability estimates at ``m`` start states.

    Attributes
    ----------
    p, low, high : (m,) arrays
        Estimate and Wilson 95 % interval.
    hits, undecided : (m,) int arrays
        Paths that reached the goal; paths still inside D \\ E at the time horizon (reported
        here, and counted as not hitting in ``p``).
    n_paths : int
    steps : int
        Path-steps simulated in total.
    wall_s : float
    """

    p: np.ndarray
    low: np.ndarray
    high: np.ndarray
    hits: np.ndarray
    undecided: np.ndarray
    n_paths: int
    steps: int
    wall_s: float

    def interval(self, confidence: float):
        """Wilson interval at another confidence level."""
        return wilson_interval(self.hits, self.n_paths, confidence)
