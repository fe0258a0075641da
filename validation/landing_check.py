"""4-point sideways landing interpolation for the closed loop (issue 16): a measurement, not the package's method.

The closed-loop PDE is biased low near walls by the sideways spread of the aligned scheme's
2-point landing interpolation (README, "Known limits"). This script replaces, in the closed-loop
stencil of each canonical leg (default resolution and profile), the interpolation between the two
lattice nodes bracketing each landing point by

* ``cubic``: 4-point Lagrange interpolation along the landing line (nodes A − 1, A, B, B + 1 where
  all four are interior nodes on one line; elsewhere the 2-point rule). Linear, but with negative
  weights: no maximum principle. Solved with the angular multigrid of the monotone scheme.
* ``limited``: the cubic value clipped to the range of the two bracketing nodes' values (a
  quasi-monotone limiter), which is a 2-point interpolation with a solution-dependent fraction;
  solved by Picard iteration, each step a monotone (M-matrix) system.

and compares the success probability at the start states of ``validation/results/closed_loop_check.json``
with its Monte Carlo 99 % intervals. Writes ``validation/results/landing_check.json``.

    python -m validation.landing_check
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np


from validation.common import ROOT, save_result


def _lagrange(t):
    """Weights of the 4-point Lagrange interpolation at nodes −1, 0, 1, 2, at fraction ``t``."""
    return np.stack([-t * (t - 1) * (t - 2) / 6, (t + 1) * (t - 1) * (t - 2) / 2,
                     -(t + 1) * t * (t - 2) / 2, (t + 1) * t * (t - 1) / 6], axis=1)


class Landing:
    """The landing structure of an aligned closed-loop stencil: per row the bracket columns A and B
    (at each of the nh landing headings, weights ``hw``), the fraction t, the transport rate, and
    where the 4-point stencil applies (``ok``)."""

    def __init__(self, grid, labels, stencil):
        from srhc_pde.core.grid import INTERIOR

        T, R = stencil.targets, stencil.rates
        self.w = w = T.shape[1] - 2
        self.nh = nh = w // 2
        rA, rB = R[:, :nh].sum(1), R[:, nh:w].sum(1)
        self.rate = rate = rA + rB
        self.t = np.where(rate > 0, rB / np.where(rate > 0, rate, 1), 0.0)
        self.hw = np.where((rA > 0)[:, None], R[:, :nh] / np.where(rA > 0, rA, 1)[:, None],
                           R[:, nh:w] / np.where(rB > 0, rB, 1)[:, None])
        self.A, self.B = T[:, :nh], T[:, nh:w]
        self.d = d = self.B[:, 0] - self.A[:, 0]  # one lattice step along the landing line
        nl, nt = labels.ravel(), grid.n_theta

        def interior(x):
            xc = np.clip(x, 0, grid.size - 1)
            return (x >= 0) & (x < grid.size) & (nl[xc // nt] == INTERIOR)

        ok = (rA > 0) & (rB > 0) & (d != 0)
        for h in range(nh):
            ok &= interior(self.A[:, h] - d) & interior(self.B[:, h] + d)
        ends = [grid.node_states(np.clip(x, 0, grid.size - 1))[:, :2] for x in (self.A[:, 0] - d, self.B[:, 0] + d)]
        ok &= np.abs(np.hypot(*(ends[1] - ends[0]).T) - 3 * grid.h) < 1e-6  # the four nodes on one line
        self.ok = ok
        self.L = _lagrange(self.t)

    def cubic_stencil(self, stencil):
        """The stencil with 4-point landings where they apply (negative weights)."""
        from srhc_pde.numerics.stencil import Stencil

        T, R, ok, d = stencil.targets, stencil.rates, self.ok, self.d
        targets, rates = [], []
        for h in range(self.nh):
            for lat, col in ((0, self.A[:, h] - d), (1, self.A[:, h]), (2, self.B[:, h]), (3, self.B[:, h] + d)):
                linear = {1: self.rate * (1 - self.t), 2: self.rate * self.t}.get(lat, 0.0) * self.hw[:, h]
                targets.append(np.where(ok | (lat in (1, 2)), col, T[:, 0]))
                rates.append(np.where(ok, self.rate * self.L[:, lat] * self.hw[:, h], linear))
        targets = np.stack(targets + [T[:, self.w], T[:, self.w + 1]], axis=1)
        rates = np.stack(rates + [R[:, self.w], R[:, self.w + 1]], axis=1)
        return Stencil(np.where(rates != 0, targets, T[:, :1]), rates, stencil.exit_rates, stencil.exit_states,
                       stencil.exit_kinds)

    def limited_stencil(self, stencil, full):
        """The 2-point landing whose fraction gives the cubic value clipped to the bracket's range at
        the node values ``full`` (monotone); returns the stencil and the fraction of rows limited."""
        from srhc_pde.numerics.stencil import Stencil

        r = np.flatnonzero(self.ok)

        def at(X):
            return np.sum(self.hw[r] * full[X[r]], axis=1)

        vm, va, vb, vp = at(self.A - self.d[:, None]), at(self.A), at(self.B), at(self.B + self.d[:, None])
        cubic = self.L[r, 0] * vm + self.L[r, 1] * va + self.L[r, 2] * vb + self.L[r, 3] * vp
        v = np.clip(cubic, np.minimum(va, vb), np.maximum(va, vb))
        span = vb - va
        tau = np.where(np.abs(span) > 1e-14, (v - va) / np.where(np.abs(span) > 1e-14, span, 1.0), self.t[r])
        tau = np.clip(tau, 0.0, 1.0)
        R = stencil.rates.copy()
        R[r, : self.nh] = (self.rate[r] * (1 - tau))[:, None] * self.hw[r]
        R[r, self.nh: self.w] = (self.rate[r] * tau)[:, None] * self.hw[r]
        return Stencil(stencil.targets, R, stencil.exit_rates, stencil.exit_states, stencil.exit_kinds), \
            float(np.mean(cubic != v))


def assemble_any(grid, labels, unknowns, stencil):
    """:func:`srhc_pde.numerics.assembly.assemble` without the non-negativity check (goal value 1)."""
    import scipy.sparse as sp

    from srhc_pde.core.grid import GOAL
    from srhc_pde.numerics.assembly import LinearSystem

    n = len(unknowns)
    index = np.full(grid.size, -1, dtype=np.int64)
    index[unknowns] = np.arange(n)
    node_values = (grid.node_labels(labels) == GOAL).astype(float)
    T, R = stencil.targets, stencil.rates
    col = index[T]
    diag = R.sum(1) + stencil.exit_rates.sum(1)
    rb, cb = np.nonzero((col < 0) & (R != 0))
    b = np.bincount(rb, weights=R[rb, cb] * node_values[T[rb, cb]], minlength=n)
    b = b + (stencil.exit_rates * ((stencil.exit_kinds == GOAL) & (stencil.exit_rates > 0))).sum(1)
    m = (col >= 0) & (R != 0)
    rows = np.broadcast_to(np.arange(n)[:, None], R.shape)
    A = sp.csr_matrix((np.concatenate([diag, -R[m]]), (np.concatenate([np.arange(n), rows[m]]),
                                                        np.concatenate([np.arange(n), col[m]]))), shape=(n, n))
    return LinearSystem(A, b, unknowns, node_values)


def closed_loop_variants(field, profile, model, picard_tol=1e-7, picard_max=20):
    """Node values of the closed-loop success probability: ``linear`` (the package's), ``cubic`` and
    ``limited``, with statistics."""
    from srhc_pde.numerics.aligned import aligned_stencil
    from srhc_pde.core.feedback import node_commands
    from srhc_pde.core.grid import INTERIOR
    from srhc_pde.numerics.assembly import Discretization, assemble
    from srhc_pde.numerics.solvers import make_solver

    grid, labels = field.grid, field.labels
    unknowns = grid.nodes_labelled(labels, INTERIOR)
    c = node_commands(field, profile).ravel()[unknowns]
    speed, omega = profile.speeds[c], profile.rates[c]
    st = aligned_stencil(grid, labels, unknowns, speed=speed, sigma=model.sigma, omega=omega, domain=field.domain)
    land = Landing(grid, labels, st)
    fam = Discretization(grid, labels, speed, model.sigma, omega=omega, scheme="aligned", domain=field.domain)
    slv = make_solver("angular", maxiter=1000)
    out, stats = {}, {"rows_4_point": float(land.ok.mean())}
    base = assemble(grid, labels, unknowns, st)
    p, _ = slv(base.A, base.b, family=fam)
    out["linear"] = base.full(p)
    cub = assemble_any(grid, labels, unknowns, land.cubic_stencil(st))
    pc, _ = slv(cub.A, cub.b, family=fam)
    out["cubic"] = cub.full(pc)
    stats["cubic_range"] = [float(pc.min()), float(pc.max())]
    t0, full, history = time.perf_counter(), out["linear"], []
    for _ in range(picard_max):
        lim, limited = land.limited_stencil(st, full)
        sysm = assemble(grid, labels, unknowns, lim)  # monotone: the package's own assembly accepts it
        p_new, s = slv(sysm.A, sysm.b, x0=p, family=fam)
        change = float(np.abs(p_new - p).max())
        history.append({"change": change, "solver_iterations": s["iterations"], "rows_limited": limited})
        p, full = p_new, sysm.full(p_new)
        if change < picard_tol:
            break
    out["limited"] = full
    stats.update(limited_range=[float(p.min()), float(p.max())], picard=history, picard_s=time.perf_counter() - t0)
    return out, stats


def main(argv=None) -> int:
    import srhc_pde
    from srhc_pde.core.commands import load_profile
    from srhc_pde.core.field import Field, FieldKind

    check = json.loads((ROOT / "validation" / "results" / "closed_loop_check.json").read_text())
    profile = load_profile(check.get("profile", "octoroach"))
    model = srhc_pde.DubinsModel()
    rows, doc = [], {"closed_loop_check_commit": check["commit"], "domains": {}}
    for name in ("straight", "left", "right"):
        mine = [r for r in check["rows"] if r["domain"] == name]
        q = np.array([r["state"] for r in mine])
        lo, hi, mc = (np.array([r[k] for r in mine]) for k in ("mc_low99", "mc_high99", "mc"))
        f = srhc_pde.solve_field(srhc_pde.load_domain(name), model)
        values, stats = closed_loop_variants(f, profile, model)
        summary = {}
        for variant, full in values.items():
            g = np.clip(full.reshape(f.grid.shape), 0.0, 1.0)
            v = Field(f.domain, f.grid, g, np.zeros(f.grid.shape), f.labels, {"model": model.describe()},
                      kind=FieldKind.CLOSED_LOOP).probability(q)
            inside = (v >= lo) & (v <= hi)
            summary[variant] = {"inside99": int(inside.sum()), "states": len(q),
                                "max_error": float(np.abs(v - mc).max()), "values": v.tolist()}
            print(f"{name:8s} {variant:8s} inside the 99 % interval at {inside.sum()}/{len(q)}, "
                  f"max |PDE - MC| {np.abs(v - mc).max():.4f}", flush=True)
        print(f"{name:8s} 4-point rows {stats['rows_4_point']:.3f}; cubic range [{stats['cubic_range'][0]:.4f}, "
              f"{stats['cubic_range'][1]:.4f}]; limited: {len(stats['picard'])} Picard steps in "
              f"{stats['picard_s']:.0f} s, last change {stats['picard'][-1]['change']:.1e}", flush=True)
        doc["domains"][name] = {"summary": summary, "stats": stats, "mc": mc.tolist()}
        rows.append(summary)
    for variant in ("linear", "cubic", "limited"):
        n_in = sum(s[variant]["inside99"] for s in rows)
        worst = max(s[variant]["max_error"] for s in rows)
        print(f"{variant:8s}: {n_in}/{sum(s[variant]['states'] for s in rows)} inside, max error {worst:.4f}")
    save_result("landing_check", doc)
    return 0


if __name__ == "__main__":
    sys.exit(main())
