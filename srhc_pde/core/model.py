"""The stochastic Dubins car (DESIGN §2).

    dx = v cos θ dt,   dy = v sin θ dt,   dθ = ω dt + σ dW

Units: mm, s, rad. σ is in rad/√s and may be a constant or a function σ(x, y, θ).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Union

import numpy as np

from .errors import ModelError

__all__ = ["DubinsModel"]

SigmaLike = Union[float, Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]]


@dataclass(frozen=True)
class DubinsModel:
    """Stochastic Dubins car with fixed forward speed.

    Parameters
    ----------
    v : float
        Forward speed in mm/s (> 0). The OctoRoACH identification gave 20 mm/s.
    sigma : float or callable
        Heading noise intensity in rad/√s (> 0), or a vectorized callable
        ``sigma(x, y, theta) -> array`` (mm, mm, rad) that must be finite and positive
        wherever it is evaluated.
    """

    v: float = 20.0
    sigma: SigmaLike = 0.25

    def __post_init__(self):
        try:
            v = float(self.v)
        except (TypeError, ValueError):
            raise ModelError(f"model speed v must be a number in mm/s, got {self.v!r}") from None
        if not math.isfinite(v) or v <= 0:
            raise ModelError(f"model speed v must be finite and > 0 mm/s, got {self.v!r}")
        object.__setattr__(self, "v", v)
        if not callable(self.sigma):
            try:
                s = float(self.sigma)
            except (TypeError, ValueError):
                raise ModelError(
                    f"model noise sigma must be a number in rad/sqrt(s) or a callable, got {self.sigma!r}"
                ) from None
            if not math.isfinite(s) or s <= 0:
                raise ModelError(f"model noise sigma must be finite and > 0 rad/sqrt(s), got {self.sigma!r}")
            object.__setattr__(self, "sigma", s)

    @property
    def sigma_is_constant(self) -> bool:
        """True when σ is a plain number."""
        return not callable(self.sigma)

    def sigma_at(self, x, y, theta) -> np.ndarray:
        """σ evaluated at states (broadcast arrays, mm, mm, rad); checked finite and positive."""
        x, y, theta = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float), np.asarray(theta, float))
        if self.sigma_is_constant:
            return np.full(x.shape, self.sigma)
        s = np.broadcast_to(np.asarray(self.sigma(x, y, theta), dtype=float), x.shape)
        bad = ~(np.isfinite(s) & (s > 0))
        if bad.any():
            i = np.flatnonzero(bad.ravel())[0]
            raise ModelError(
                f"sigma(x, y, theta) must be finite and > 0; got {s.ravel()[i]!r} at "
                f"(x={x.ravel()[i]:g} mm, y={y.ravel()[i]:g} mm, theta={theta.ravel()[i]:g} rad)"
            )
        return np.array(s, dtype=float)

    def describe(self) -> dict:
        """JSON-able description (a callable σ is recorded by its name)."""
        sigma = self.sigma if self.sigma_is_constant else f"callable:{getattr(self.sigma, '__name__', 'sigma')}"
        return {"v": self.v, "sigma": sigma}
