"""Identify v, σ and the commands' achieved rates from open-loop runs (:class:`~srhc_pde.lab.readers.Run`,
read by :mod:`srhc_pde.lab.readers`). Labels are free text: runs are grouped by label and labels
that match a profile's command names update those commands.

Estimators, per label (every run is one constant command):

- *angular rate* ω: the maximum-likelihood drift of a Brownian heading, the unwrapped heading
  change over the total time, Σ(θ_end − θ_start) / ΣT (unbiased under measurement noise too);
- *σ*: the noise-corrected quadratic variation of the heading residual r = Δθ − ω Δt,
  σ² = (Σ r_i² + 2 Σ r_i r_{i+1}) / ΣΔt. White measurement noise of variance η² adds 2η² to
  each r_i² and −η² to each adjacent product, so the correction removes it; sampling may be
  irregular (each increment carries its own Δt), and an interval longer than ``gap_s`` splits a
  run into segments;
- *speed*: the displacement projected on the measured mean heading of each interval,
  Σ Δp·(cos θ̄, sin θ̄) (position noise averages out, unlike a path length), divided by its
  expectation per unit speed, Σ Δt exp(−σ²Δt/8 − η²/4) sinc(ωΔt/2) (heading diffusion and
  turning within the interval, heading noise η² from the lag-1 autocovariance);
- *outliers*: increments whose residual is more than 8 robust standard deviations (1.4826·MAD)
  from the median are dropped (motion-capture glitches, heading flips);
- *intervals*: for the rate the exact normal interval ω̂ ± 1.96 σ̂/√T; for speed and σ a 95 %
  percentile bootstrap over runs (runs resampled with replacement, 400 times).

v is the speed of the label ``Straight`` when there is one (else of the label with the smallest
|ω|), σ is pooled over every label's increments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .readers import Run

__all__ = ["identify", "Identification", "identified_profile", "write_profile", "heading_offset", "with_heading_offset",
           "MAX_HEADING_OFFSET_DEG"]

#: Straight runs that travel further than this off their measured heading make identify refuse
#: (the tracked body's x axis is not the robot's forward direction: give --heading-offset).
MAX_HEADING_OFFSET_DEG = 10.0

def _increments(run: Run, gap_s: float):
    """Per-interval Δt, Δθ, Δx, Δy, mean heading, and the segment index (split at gaps)."""
    dt = np.diff(run.t)
    seg = np.concatenate([[0], np.cumsum(dt > gap_s)])[:-1]
    return dt, np.diff(run.theta), np.diff(run.x), np.diff(run.y), 0.5 * (run.theta[1:] + run.theta[:-1]), seg


def _robust_keep(r: np.ndarray) -> np.ndarray:
    med = np.median(r)
    mad = 1.4826 * np.median(np.abs(r - med))
    return np.abs(r - med) <= 8 * mad if mad > 0 else np.ones(len(r), bool)


def _estimate(runs: list[Run], gap_s: float) -> dict:
    """Point estimates for one label's runs: rate, speed, and the QV sums for σ."""
    T = dth = 0.0
    parts = []
    for run in runs:
        dt, dth_i, dx, dy, thm, seg = _increments(run, gap_s)
        T += dt.sum()
        dth += dth_i.sum()
        parts.append((dt, dth_i, dx, dy, thm, seg))
    omega = dth / T
    qv = ac = tq = 0.0
    kept = []
    for dt, dth_i, dx, dy, thm, seg in parts:
        r = dth_i - omega * dt
        keep = _robust_keep(r / np.sqrt(dt))
        ok = keep & (dt <= gap_s)
        qv += np.sum(r[ok] ** 2)
        tq += np.sum(dt[ok])
        adjacent = ok[:-1] & ok[1:] & (seg[:-1] == seg[1:])
        ac += np.sum(r[:-1][adjacent] * r[1:][adjacent])
        kept.append((dt[keep], (dx * np.cos(thm) + dy * np.sin(thm))[keep]))
    noise_var = max(0.0, -ac / max(1, sum(len(p[0]) for p in parts)))
    return {"omega": omega, "qv": qv + 2 * ac, "qv_time": tq, "heading_noise_var": noise_var, "time": T,
            "projections": kept}


def _speed(e: dict, sigma: float) -> float:
    """Speed from the projected displacements. Over an interval Δt the heading deviates from the
    mean of its end values by σ(W(s) − W(Δt)/2) + ω(s − Δt/2), plus the measurement noise of the
    mean (variance η²/2), so E[projection] = v Δt exp(−σ²Δt/8 − η²/4) sin(ωΔt/2)/(ωΔt/2)."""
    num = den = 0.0
    for dt, proj in e["projections"]:
        half = 0.5 * e["omega"] * dt
        sinc = np.where(np.abs(half) > 1e-9, np.sin(half) / np.where(half == 0, 1, half), 1.0)
        num += proj.sum()
        den += np.sum(dt * np.exp(-sigma**2 * dt / 8 - e["heading_noise_var"] / 4) * sinc)
    return float(num / den)


@dataclass
class Identification:
    """Estimates with 95 % bootstrap intervals; ``commands`` keyed by label."""

    v: float
    v_ci: tuple
    sigma: float
    sigma_ci: tuple
    commands: dict = field(default_factory=dict)
    runs: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"v": self.v, "v_ci": list(self.v_ci), "sigma": self.sigma, "sigma_ci": list(self.sigma_ci),
                "commands": self.commands, "runs": self.runs}


def identify(runs: list[Run], gap_s: float = 1.0, bootstrap: int = 400, seed: int = 0) -> Identification:
    """Estimate v, σ and each label's achieved rate and speed (see the module docstring)."""
    labels: dict[str, list[Run]] = {}
    for r in runs:
        labels.setdefault(r.label, []).append(r)
    rng = np.random.default_rng(seed)

    def pooled(groups):
        est = {lab: _estimate(rs, gap_s) for lab, rs in groups.items()}
        qv = sum(e["qv"] for e in est.values())
        tq = sum(e["qv_time"] for e in est.values())
        sigma = math.sqrt(max(qv, 0.0) / tq)
        for e in est.values():
            e["speed"] = _speed(e, sigma)
        return est, sigma

    est, sigma = pooled(labels)
    boot = []
    for _ in range(bootstrap):
        sample = {lab: [rs[i] for i in rng.integers(0, len(rs), len(rs))] for lab, rs in labels.items()}
        boot.append(pooled(sample))

    def ci(values):
        lo, hi = np.percentile(values, [2.5, 97.5])
        return float(lo), float(hi)

    commands = {}
    for lab, e in est.items():
        # the rate's sampling distribution is known: N(ω, σ²/T) for a Brownian heading with drift
        half = 1.96 * sigma / math.sqrt(e["time"])
        commands[lab] = {"rate": float(e["omega"]), "rate_ci": (float(e["omega"] - half), float(e["omega"] + half)),
                         "speed": float(e["speed"]), "speed_ci": ci([b[0][lab]["speed"] for b in boot]),
                         "runs": len(labels[lab]), "time_s": float(e["time"]),
                         "heading_noise_rad": math.sqrt(e["heading_noise_var"])}
    straight = "Straight" if "Straight" in est else min(est, key=lambda k: abs(est[k]["omega"]))
    return Identification(float(commands[straight]["speed"]), commands[straight]["speed_ci"], float(sigma),
                          ci([b[1] for b in boot]), commands,
                          {"count": len(runs), "labels": sorted(labels), "speed_from": straight})


def with_heading_offset(runs: list[Run], offset_rad: float) -> list[Run]:
    """``runs`` with ``offset_rad`` added to every heading (the robot's forward direction is the
    tracked body's x axis turned by the offset)."""
    import dataclasses

    return [dataclasses.replace(r, theta=r.theta + offset_rad) for r in runs]


def heading_offset(runs: list[Run]) -> tuple[float, str, int]:
    """The angle from the measured heading to the direction of travel in the straight runs
    (label ``Straight``, else the label whose heading turns least): the circular mean, weighted by
    distance, of atan2(Δy, Δx) − θ̄ over each sample interval. Returns ``(offset rad in (−π, π],
    label, intervals used)``; 0 when the runs hardly move."""
    labels = {r.label for r in runs}
    if "Straight" in labels:
        label = "Straight"
    else:
        def turn(lab):
            rs = [r for r in runs if r.label == lab]
            return abs(sum(r.theta[-1] - r.theta[0] for r in rs)) / max(sum(r.t[-1] - r.t[0] for r in rs), 1e-9)
        label = min(sorted(labels), key=turn)
    c = s = 0.0
    n = 0
    for r in runs:
        if r.label != label:
            continue
        dx, dy = np.diff(r.x), np.diff(r.y)
        mean_heading = r.theta[:-1] + 0.5 * np.diff(r.theta)
        step = np.hypot(dx, dy)
        ok = np.isfinite(step) & (step > 0)
        off = np.arctan2(dy[ok], dx[ok]) - mean_heading[ok]
        c += float(np.sum(step[ok] * np.cos(off)))
        s += float(np.sum(step[ok] * np.sin(off)))
        n += int(ok.sum())
    return (math.atan2(s, c) if n else 0.0), label, n


def identified_profile(base, res: Identification):
    """``base`` (a RobotProfile) with the identified rates and speeds of the labels that match its
    command names and ``model = (v, σ)``; returns ``(profile, comments, updated names)``, the
    comments giving each value's interval or saying it was kept from the base profile."""
    import dataclasses

    commands, comments, updated = [], {}, []
    for c in base.commands:
        if c.name in res.commands:
            e = res.commands[c.name]
            c = dataclasses.replace(c, rate=float(e["rate"]), speed=float(e["speed"]))
            comments[c.name] = (f"identified: rate CI [{e['rate_ci'][0]:.4g}, {e['rate_ci'][1]:.4g}] rad/s, "
                                f"speed CI [{e['speed_ci'][0]:.4g}, {e['speed_ci'][1]:.4g}] mm/s")
            updated.append(c.name)
        else:
            comments[c.name] = "not identified: kept from the base profile"
        commands.append(c)
    comments["model"] = (f"identified: v 95 % CI [{res.v_ci[0]:.4g}, {res.v_ci[1]:.4g}] mm/s, "
                         f"sigma 95 % CI [{res.sigma_ci[0]:.4g}, {res.sigma_ci[1]:.4g}] rad/sqrt(s)")
    notes = f"identified from {res.runs['count']} runs; v and sigma in [model]; labels {', '.join(res.runs['labels'])}"
    profile = dataclasses.replace(base, name=f"{base.name}-identified", commands=tuple(commands), notes=notes,
                                  source="", model=(res.v, res.sigma), identified=True)
    return profile, comments, updated


def write_profile(path, base, res: Identification) -> list[str]:
    """Write :func:`identified_profile` of ``base`` to ``path`` (atomic). Returns the updated names."""
    from ..core.files import atomic_write

    profile, comments, updated = identified_profile(base, res)
    text = profile.to_toml(comments)
    atomic_write(Path(path), lambda tmp: tmp.write_text(text))
    return updated
