"""Jump-rate stencils: the data a scheme hands to the assembly, and the shared θ rates."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Stencil", "theta_rates", "bernoulli"]


@dataclass(frozen=True)
class Stencil:
    """Jump rates out of each of ``n`` interior nodes.

    Attributes
    ----------
    targets : (n, K) int64
        Flat grid index of each jump's target node (interior or Dirichlet).
    rates : (n, K) float
        Jump rates (1/s), ≥ 0; zero entries are ignored.
    exit_rates : (n, Ke) float
        Rates of jumps to exact boundary points (cut cells); may have ``Ke = 0``.
    exit_states : (n, Ke, 3) float
        The boundary state (x, y, θ) each exit jump lands on.
    exit_kinds : (n, Ke) int8
        ``WALL`` (value 0) or ``GOAL`` (the goal's Dirichlet value) for each exit.
    """

    targets: np.ndarray
    rates: np.ndarray
    exit_rates: np.ndarray | None = None
    exit_states: np.ndarray | None = None
    exit_kinds: np.ndarray | None = None


def bernoulli(x):
    """B(x) = x / (eˣ − 1), with B(0) = 1; positive for every real x."""
    x = np.asarray(x, dtype=float)
    small = np.abs(x) < 1e-6
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        out = x / np.expm1(x)
    out = np.where(small, 1.0 - 0.5 * x, out)
    return np.where(x > 700, 0.0, out)


def theta_rates(sigma, omega, dth: float):
    """Jump rates to θ_{k+1} and θ_{k−1} for ω ∂θ + ½σ² ∂θθ (Scharfetter–Gummel fitting).

    With D = σ²/(2Δθ²) and Péclet number P = ω/(Δθ·D) the rates are D·B(−P) and D·B(P): positive
    for any ω (monotone), central differencing when |P| is small, upwinding when it is large,
    and exact for constant coefficients in 1D. Plain upwinding would add a numerical θ-diffusion
    |ω|Δθ/2, which at the robot's sharp turns (0.6 rad/s) and nθ = 32 is three times σ²/2.
    """
    D = 0.5 * np.asarray(sigma, float) ** 2 / dth**2
    omega = np.asarray(omega, float)
    if not omega.any():  # no drift: plain central diffusion (B(0) = 1)
        D = np.broadcast_to(D, np.broadcast_shapes(D.shape, omega.shape))
        return D.copy(), D.copy()
    P = omega / (dth * D)
    return D * bernoulli(-P), D * bernoulli(P)
