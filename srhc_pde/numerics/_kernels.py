"""numba kernels of :mod:`srhc_pde.numerics.matrixfree` (imported only where numba is installed).

Every kernel takes the operator's arrays in the order of ``StencilOperator._args``: the planar
nodes ``pflat`` and ``rank_of``; the regular rows' table ``off, tbase, tstride, rate, inv``; the
sweep layout ``base, stride`` (unknown (r, k) at ``base[k] + r·stride[k]``); the irregular rows
``irregular, indptr, indices, data``.
"""

from __future__ import annotations

import numba

__all__ = ["matvec", "gauss_seidel", "columns"]

_jit = numba.njit(cache=True, error_model="numpy")


@_jit
def gauss_seidel(x, b, order, lo, hi, forward, pflat, rank_of, off, tbase, tstride, rate, inv, base, stride,
                 irregular, indptr, indices, data):
    """One Gauss–Seidel pass over the rows of headings ``lo:hi`` (one quadrant, contiguous in the
    layout) at the planar nodes ``order``, planar node major, forward or backward; ``x`` in place."""
    P, H, E = order.shape[0], hi - lo, off.shape[1]
    start = base[lo]
    for ii in range(P):
        r = order[ii] if forward else order[P - 1 - ii]
        first = irregular[r]
        row0 = start + r * H
        for hh in range(H):
            q = hh if forward else H - 1 - hh
            k = lo + q
            u = row0 + q
            acc = b[u]
            if first < 0:
                at = pflat[r]
                for e in range(E):
                    acc += rate[k, e] * x[tbase[k, e] + rank_of[at + off[k, e]] * tstride[k, e]]
                x[u] = acc * inv[k]
            else:
                row = first + k
                d = 0.0
                for jj in range(indptr[row], indptr[row + 1]):
                    j = indices[jj]
                    if j == u:
                        d += data[jj]
                    else:
                        acc -= data[jj] * x[j]
                x[u] = acc / d


@_jit
def matvec(x, y, pflat, rank_of, off, tbase, tstride, rate, inv, base, stride, irregular, indptr, indices, data):
    """``y = A x``."""
    nt, E = base.shape[0], off.shape[1]
    for r in range(pflat.shape[0]):
        first = irregular[r]
        for k in range(nt):
            u = base[k] + r * stride[k]
            if first < 0:
                at = pflat[r]
                acc = x[u] / inv[k]
                for e in range(E):
                    acc -= rate[k, e] * x[tbase[k, e] + rank_of[at + off[k, e]] * tstride[k, e]]
            else:
                row = first + k
                acc = 0.0
                for jj in range(indptr[row], indptr[row + 1]):
                    acc += data[jj] * x[indices[jj]]
            y[u] = acc


@_jit
def columns(cols, vals, counts, pflat, rank_of, off, tbase, tstride, rate, inv, base, stride, irregular, indptr,
            indices, data):
    """Every row's column indices and values (row u: ``cols[u, :counts[u]]``), diagonal first for
    regular rows; duplicates are left to the caller to sum."""
    nt, E = base.shape[0], off.shape[1]
    for r in range(pflat.shape[0]):
        first = irregular[r]
        for k in range(nt):
            u = base[k] + r * stride[k]
            c = 0
            if first < 0:
                at = pflat[r]
                cols[u, 0] = u
                vals[u, 0] = 1.0 / inv[k]
                c = 1
                for e in range(E):
                    if rate[k, e] != 0.0:
                        cols[u, c] = tbase[k, e] + rank_of[at + off[k, e]] * tstride[k, e]
                        vals[u, c] = -rate[k, e]
                        c += 1
            else:
                row = first + k
                for jj in range(indptr[row], indptr[row + 1]):
                    cols[u, c] = indices[jj]
                    vals[u, c] = data[jj]
                    c += 1
            counts[u] = c
