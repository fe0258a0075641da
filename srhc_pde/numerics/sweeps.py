"""Transport-sweep smoothing and angular multigrid for the field equations (DESIGN §4).

*Sweeps.* In every scheme here a node's transport jump goes downstream only, so for the
headings of one quadrant (signs of cos θ and sin θ) Gauss–Seidel in the matching lattice order
solves the transport exactly. Forward and backward Gauss–Seidel in the natural order (x, y, θ
ascending) and in the order with y reversed cover the four quadrants ("4 sweeps").

*Angular multigrid.* What sweeps leave is the coupling between headings through θ-diffusion,
which grows under refinement (the θ-jump rate σ²/Δθ² grows faster than the transport rate
s/h). Those errors are smooth in θ, so the coarse levels keep the spatial grid and halve nθ,
rediscretizing the operator (same scheme, injected coefficients); restriction is full
weighting in θ and prolongation linear interpolation in θ. A V-cycle smoothing before and after
each coarse correction with two quadrant-ordered passes (every heading swept downstream once
per pass, a quarter of the four full sweeps) is iterated as x ← x + M(b − Ax) (GMRES with it as
preconditioner where that contracts too little; :meth:`KrylovPreconditioner.solve`); step counts
stay flat when h and Δθ are refined together (see validation/results/bench_solve.json).
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from .orderings import MultigridFamily

__all__ = ["SweepSmoother", "QuadrantSmoother", "KrylovPreconditioner", "SweepPreconditioner", "AngularMultigrid",
           "coarse_levels", "COARSE_DTYPE", "norm", "residual_vector"]


def norm(v: np.ndarray) -> float:
    """The Euclidean norm of a 1-d float array, without BLAS.

    ``np.linalg.norm`` calls OpenBLAS's ``ddot``, which on vectors this long wakes its worker
    threads, and they spin for a while after every call: a default solve took 1.5 s of CPU for
    0.9 s of wall time. On a 2-core machine that takes the second core from a second solve (a
    plan's workers) or the cache writer, for a product bound by memory bandwidth. numpy's own
    sum-of-products loop does not (the default left and right fields solved side by side in two
    fresh processes: 1.27–1.49 s each against 1.62–1.93 s, scratch, 4 runs alternating).
    """
    v = np.asarray(v, dtype=float)  # (no copy for a float vector; an integer one would sum in integers)
    return float(np.sqrt(np.einsum("i,i->", v, v)))


def residual_vector(A, x, b):
    """``b − A x`` in one new vector (not two: a solve's peak memory is its time in a fresh process)."""
    out = A @ x
    return np.subtract(b, out, out=out)


@functools.cache
def gauss_seidel():
    """pyamg's Gauss–Seidel kernel (``pyamg.amg_core.gauss_seidel``), without importing pyamg.

    ``import pyamg`` loads all its solvers, scipy.sparse.linalg and scipy.linalg: 60–120 ms and
    27 MB of a default field solve's 1–1.5 s and 370–450 MB in a fresh process, where the angular
    solver needs this one compiled kernel. Its extension module is loaded from the package's files (2 ms) under its
    own name, so that a later ``import pyamg`` (the AMG solvers) uses the same module. Where
    that fails (another layout of the package), pyamg is imported.
    """
    import importlib.machinery
    import importlib.util
    import sys

    name = "pyamg.amg_core.relaxation"
    try:
        module = sys.modules.get(name)
        if module is None:
            spec = importlib.util.find_spec("pyamg")  # locates the package without running it
            folder = Path(spec.submodule_search_locations[0]) / "amg_core"
            path = next(p for p in (folder / f"relaxation{suffix}" for suffix in importlib.machinery.EXTENSION_SUFFIXES)
                        if p.is_file())
            loader = importlib.machinery.ExtensionFileLoader(name, str(path))
            module = importlib.util.module_from_spec(importlib.util.spec_from_file_location(name, path, loader=loader))
            loader.exec_module(module)
            sys.modules[name] = module
        return module.gauss_seidel
    except Exception:  # noqa: BLE001 - any other layout: the package's own import
        from pyamg import amg_core

        return amg_core.gauss_seidel


def _gs(M, x, b):
    gs = gauss_seidel()
    n = M.shape[0]
    gs(M.indptr, M.indices, M.data, x, b, 0, n, 1)
    gs(M.indptr, M.indices, M.data, x, b, n - 1, -1, -1)


def permuted(A, perm):
    """``P A Pᵀ`` for the permutation ``perm`` (new position → old index), CSR with its column
    indices renumbered in place and left unsorted (Gauss–Seidel, its only use, does not need them
    sorted; sorting cost a tenth of the set-up)."""
    Ap = A[perm]  # row gather
    inv = np.empty(len(perm), dtype=Ap.indices.dtype)
    inv[perm] = np.arange(len(perm), dtype=Ap.indices.dtype)
    np.take(inv, Ap.indices, out=Ap.indices, mode="clip")  # "raise" would buffer the output
    Ap.has_sorted_indices = False
    return Ap


class SweepSmoother:
    """Forward and backward Gauss–Seidel in the matrix order and in each extra ordering."""

    def __init__(self, A, orderings=()):
        A = A.tocsr()
        A.sort_indices()
        self.A = A
        self.n = A.shape[0]
        self.copies = []
        for perm in orderings:
            perm = np.asarray(perm, dtype=np.int64)
            self.copies.append((perm, permuted(A, perm)))

    def smooth(self, x, r, times: int = 1):
        """``times`` rounds of all sweeps on ``A x = r``, in place; returns ``x``."""
        for _ in range(times):
            _gs(self.A, x, r)
            for perm, Ap in self.copies:
                xp, rp = x[perm], r[perm]
                _gs(Ap, xp, rp)
                x[perm] = xp
        return x


class QuadrantSmoother:
    """Two Gauss–Seidel passes in the quadrant ordering (:func:`~srhc_pde.numerics.orderings.quadrant_ordering`):
    each pass visits every row once, each heading quadrant in its own downstream order; the second
    pass takes the quadrants in reverse order. A quarter of the work of the four full sweeps per
    pass; used on the angular multigrid levels, where the coarse levels carry the θ coupling."""

    def __init__(self, A, ordering, passes: int = 2):
        self._gs = gauss_seidel()
        perm, bounds, forward = ordering
        A = A.tocsr()
        self.A = A
        self.n = A.shape[0]
        # a system already in this order (rows from tables, Discretization) is swept as it is
        self.perm = None if np.array_equal(perm, np.arange(self.n)) else np.asarray(perm, dtype=np.int64)
        self.Ap = A if self.perm is None else permuted(A, self.perm)
        self.blocks = [(int(bounds[q]), int(bounds[q + 1]), bool(forward[q])) for q in range(4)
                       if bounds[q + 1] > bounds[q]]
        self.passes = passes

    def smooth(self, x, r, times: int = 1):
        """``times`` × ``passes`` passes on ``A x = r``, in place; returns ``x``."""
        M, p = self.Ap, self.perm
        xp, rp = (x, np.ascontiguousarray(r)) if p is None else (x[p], np.ascontiguousarray(r[p]))
        for t in range(times * self.passes):
            for lo, hi, fwd in (self.blocks if t % 2 == 0 else self.blocks[::-1]):
                if fwd:
                    self._gs(M.indptr, M.indices, M.data, xp, rp, lo, hi, 1)
                else:
                    self._gs(M.indptr, M.indices, M.data, xp, rp, hi - 1, lo - 1, -1)
        if p is not None:
            x[p] = xp
        return x


class KrylovPreconditioner:
    """A preconditioner ``apply(r)`` for ``A``, solved with by stationary iteration while it
    contracts fast, else by restarted GMRES (scipy, restart 60)."""

    A = None
    restart = 60
    #: the stationary iteration goes on while each step cuts the true residual at least this much.
    #: 0.6 by measurement: at the default resolution a closed loop's second step cuts it only
    #: 0.24–0.49× and the later ones 0.03–0.24×, and its stationary iteration converges in 7–11
    #: steps where GMRES, taking over at 0.3, needed as many iterations at about twice the cost of
    #: each (left leg, default profile: solve 1.67 s against 2.51 s, medians of 3 fresh processes,
    #: ``validation/results/bench_closedloop_stationary.json``). The sweeps alone cut it 0.34–0.56×
    #: a step at h = 2 mm, nθ = 32, where stationary steps are quicker than GMRES (left leg: 11 in
    #: 0.25–0.28 s against 10 iterations in 0.36–0.41 s, scratch), and 0.59–0.69× at the default
    #: resolution, where GMRES takes over after a step or two.
    contraction = 0.6
    #: two stationary steps in a row that cut the residual less than this (but at least
    #: :attr:`contraction`) ask the preconditioner for a deeper hierarchy (:meth:`deepen`). 0.15 by
    #: measurement: the field equations on the canonical legs cut it 0.03–0.06× a step and never ask;
    #: a plain field on the 1.6 m clutter room at 8 mm / 32 headings took 21 steps at about 0.4× and
    #: takes 8 with one more level (16 headings), a slow-profile closed loop on a 140 mm corridor leg
    #: 11 steps at about 0.2× and 7 with it.
    deepen_above = 0.15

    def apply(self, r):  # pragma: no cover - every subclass defines it
        raise NotImplementedError

    def cycle(self, x, b):
        """``x + M(b − A x)``, written into ``x`` (which it returns)."""
        x += self.apply(residual_vector(self.A, x, b))
        return x

    def deepen(self) -> bool:
        """Add a coarser level to the preconditioner; False when there is none to add (here)."""
        return False

    def solve(self, b, x0, tol, maxiter, residuals):
        """Solve ``A x = b`` to relative residual ``tol``; returns ``(x, info)`` (0 converged, > 0
        iteration budget spent).

        First the stationary iteration x ← x + M(b − A x) with this preconditioner M (:meth:`cycle`:
        the angular multigrid cycles on ``A x = b`` from x, in place, so that a step holds no
        vector but the iterate, its copy and the cycle's residual): one cycle and one product
        with A per step, no Krylov basis; two steps in a row that cut the
        residual less than :attr:`deepen_above`, or one that cuts it less than
        :attr:`contraction` (that step then taken again), make M deeper (:meth:`deepen`) where
        it can be. With the angular multigrid it cuts the true residual 20–30× per step on the
        field equations (2–30× on closed loops), and then it needs no more steps than GMRES and
        about 60 % of its time (left leg: 6 steps in 1.9 s against 7 iterations in 3.1 s). When a step cuts it less than :attr:`contraction` (the
        sweeps alone at the default resolution), GMRES goes on from the best iterate so far.
        ``residuals`` gets 1.0 and then, per step, the true relative residual of the stationary
        steps, or the relative preconditioned residual norm GMRES reports after each of its
        iterations.
        """
        A, n = self.A, self.A.shape[0]
        bnorm = norm(b) or 1.0
        x = np.zeros(len(b)) if x0 is None else np.asarray(x0, dtype=float)  # (no copy: never written in place)
        first = last = norm(residual_vector(A, x, b)) or 1.0
        residuals.append(1.0)
        if last <= tol * bnorm:  # a warm start that already meets the tolerance
            return x, 0
        slow = 0  # stationary steps in a row that cut the residual less than deepen_above
        while len(residuals) <= maxiter:
            step = self.cycle(x.copy(), b)
            now = norm(residual_vector(A, step, b))
            if now > self.contraction * last:
                if self.deepen():  # the step again, with the deeper hierarchy
                    slow = 0
                    continue
                break
            slow = slow + 1 if now > self.deepen_above * last else 0
            if slow >= 2 and self.deepen():
                slow = 0
            x, last = step, now
            residuals.append(now / first)
            if now <= tol * bnorm:
                return x, 0
        left = maxiter - (len(residuals) - 1)
        if left <= 0:
            return x, 1
        import scipy.sparse.linalg as spla  # only here: 20 MB and 50 ms a fresh process seldom needs

        M = spla.LinearOperator((n, n), matvec=self.apply, dtype=float)
        x, info = spla.gmres(A, b, x0=x, rtol=tol, atol=0.0, restart=self.restart,
                             maxiter=max(1, -(-left // self.restart)), M=M, callback=residuals.append,
                             callback_type="pr_norm")
        return x, int(info)


class SweepPreconditioner(KrylovPreconditioner):
    """GMRES preconditioned by one round of the four sweeps (no coarse levels)."""

    def __init__(self, A, orderings=()):
        self.smoother = SweepSmoother(A, orderings)
        self.A = self.smoother.A

    def apply(self, r):
        return self.smoother.smooth(np.zeros(self.smoother.n), np.ascontiguousarray(r, dtype=float))


#: The coarse levels' matrices and vectors (:class:`AngularMultigrid`).
COARSE_DTYPE = np.float32


def coarse_levels(n_theta: int, coarsest: int = 32) -> list[int]:
    """The heading counts of the coarse levels :class:`AngularMultigrid` sets up below ``n_theta``:
    halved while even and not under ``coarsest`` (nor 4)."""
    out = []
    while n_theta % 2 == 0 and n_theta // 2 >= max(coarsest, 4):
        n_theta //= 2
        out.append(n_theta)
    return out


class AngularMultigrid(KrylovPreconditioner):
    """Angular multigrid V-cycle (see the module docstring) as a GMRES preconditioner.

    Parameters
    ----------
    A : sparse matrix
        The fine operator, unknowns ordered planar node major, θ fastest, every planar node
        carrying all nθ headings.
    n_theta : int
    family
        Has ``operator(n_theta, dtype)`` (the rediscretized matrix) and ``quadrant_ordering(n_theta)``.
    coarsest : int
        Stop halving nθ below this (and where nθ is odd); :meth:`deepen` halves it further, down to
        4 headings, when the stationary iteration contracts slowly.
    coarse_sweeps : int
        Sweep rounds on the coarsest level.
    coarse_dtype
        Of the coarse levels' matrices and vectors. float32 by default: a coarse level only
        corrects the fine residual (computed in float64), so its rounding changes each correction
        by about 1e-7 of itself, not the solution; it halves the coarse matrices' values (the
        solve's peak memory) and the memory traffic of their sweeps.
    """

    def __init__(self, A, n_theta: int, family: MultigridFamily, coarsest: int = 32, coarse_sweeps: int = 3,
                 coarse_dtype=COARSE_DTYPE):
        self.levels = [(n_theta, QuadrantSmoother(A, family.quadrant_ordering(n_theta)))]
        self.family = family
        self.coarse_sweeps = coarse_sweeps
        self.coarse_dtype = coarse_dtype
        self.A = self.levels[0][1].A
        for nt in coarse_levels(n_theta, coarsest):
            self._add_level(nt)

    def _add_level(self, nt: int) -> None:
        A = self.family.operator(nt, self.coarse_dtype)
        self.levels.append((nt, QuadrantSmoother(A, self.family.quadrant_ordering(nt))))

    def deepen(self) -> bool:
        """Add the level with half the coarsest level's headings (rediscretized by the family);
        False where nθ there is odd or under 8."""
        nt = self.levels[-1][0]
        if nt % 2 or nt // 2 < 4:
            return False
        self._add_level(nt // 2)
        return True

    def operator_complexity(self) -> float:
        """Nonzeros over all levels / nonzeros of the fine level."""
        return sum(sm.A.nnz for _, sm in self.levels) / self.levels[0][1].A.nnz

    def __repr__(self):
        rows = "\n".join(f"  {lvl:>5} | {nt:>4} | {sm.n:>10,} | {sm.A.nnz:>11,}"
                         for lvl, (nt, sm) in enumerate(self.levels))
        return f"AngularMultigrid\n  level |   nθ |   unknowns |    nonzeros\n{rows}"

    # Restriction and prolongation go block by block between the levels' own orders
    # (SweepLayout.gather): no n-long reordered copy of a vector (the V-cycle's peak memory is a
    # solve's). The same arithmetic as on the flat order, so bitwise the same values.
    @staticmethod
    def _restrict(rf, fine, coarse, dtype):
        """Full weighting in θ, ½ at heading 2k and ¼ at 2k ± 1 around the circle: the fine
        residual (``fine``'s order) on the coarse level (``coarse``'s order, in ``dtype``)."""
        out = np.empty(coarse.size, dtype=dtype)
        nt = fine.n_theta
        for g, K in enumerate(coarse.heads):
            if len(K):
                order = coarse.orders[g]
                B = 0.5 * fine.gather(rf, 2 * K, order)
                B += 0.25 * fine.gather(rf, (2 * K + 1) % nt, order)
                B += 0.25 * fine.gather(rf, (2 * K - 1) % nt, order)
                coarse.block(out, g)[...] = B
        return out

    @staticmethod
    def _prolong_add(x, ec, coarse, fine):
        """``x`` (``fine``'s order) += the coarse correction ``ec`` interpolated linearly in θ:
        itself at heading 2k, ½ (e_k + e_k+1) at 2k + 1 around the circle."""
        nt = coarse.n_theta
        for g, J in enumerate(fine.heads):
            if len(J):
                order, X = fine.orders[g], fine.block(x, g)
                even, odd = np.flatnonzero(J % 2 == 0), np.flatnonzero(J % 2)
                if len(even):
                    X[:, even] += coarse.gather(ec, J[even] // 2, order)
                if len(odd):
                    E = coarse.gather(ec, J[odd] // 2, order)
                    E += coarse.gather(ec, (J[odd] // 2 + 1) % nt, order)
                    X[:, odd] += 0.5 * E.astype(x.dtype, copy=False)

    def _vcycle(self, level, r, x=None):
        """The V-cycle from ``level`` down on ``A x = r`` from ``x`` (default 0), in place."""
        nt, sm = self.levels[level]
        x = np.zeros(len(r), dtype=sm.A.dtype) if x is None else x
        if level == len(self.levels) - 1:
            return sm.smooth(x, r, self.coarse_sweeps)
        sm.smooth(x, r)
        fine, coarse = self.family.vector_layout(nt), self.family.vector_layout(nt // 2)
        ec = self._vcycle(level + 1, self._restrict(residual_vector(sm.A, x, r), fine, coarse, self.coarse_dtype))
        self._prolong_add(x, ec, coarse, fine)
        del ec
        return sm.smooth(x, r)

    def apply(self, r):
        return self._vcycle(0, np.ascontiguousarray(r, dtype=float))

    def cycle(self, x, b):
        return self._vcycle(0, np.ascontiguousarray(b, dtype=float), x)
