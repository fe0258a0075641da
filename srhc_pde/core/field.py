"""A solved field: g(x, y, θ) on the grid, the feedback ω* = σ² ∂θ log g, evaluation and files.

Evaluation is bilinear in (x, y) on the node values and periodic in θ (any real θ is accepted):
:meth:`Field.probability` interpolates g by 4-point Lagrange in θ, :meth:`Field.omega` ω*
linearly in θ; within a cell of a wall or of the goal both look ahead along the heading
(:mod:`srhc_pde.core.lookahead`). States outside D give g = 0 and
ω = NaN (there is no control there: callers decide what to do); states in the goal disc give
g = 1 and ω = 0.

Node values of ω* use the central difference of log g in θ,

    ω*_k = σ² (log g_{k+1} − log g_{k−1}) / (2Δθ),

with log g floored at ``log(G_FLOOR)`` (1e-250), so that ω* is finite everywhere: where a
neighbour heading underflows to 0 the control saturates towards the other heading, and at
nodes whose three headings all underflow (on walls, or cut off from the goal) ω* = 0.

A field's ``kind`` (:class:`FieldKind`) says what its values are: g, a closed-loop success
probability, or a best success probability with its policy.

Files are ``.npz`` written without pickle: arrays ``g``, ``omega``, ``labels`` (``policy`` for a
best-policy field) and ``meta`` (UTF-8 JSON as bytes: format, package version, kind, model,
domain with its geometry hash, grid, scheme, solver statistics and the checksum of
:func:`srhc_pde.core.files.array_digest`). Writes go to a temporary file that is renamed into place.
"""

from __future__ import annotations

import enum
import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .domain import Domain
from .errors import ArgumentError, FieldFileError, one_line
from .files import array_digest, atomic_write, read_npy, write_npz
from .grid import Grid
from .lookahead import lookahead, needs_lookahead
from .patch import GoalPatch, covered

__all__ = ["Field", "FieldKind", "G_FLOOR", "omega_from_g"]

G_FLOOR = 1e-250
FORMAT = "srhc-pde-field"
#: 2: one checksum with bundles (array names, dtypes and shapes hashed too); the field's kind.
FORMAT_VERSION = 2


def omega_from_g(g: np.ndarray, sigma2: np.ndarray | float, dtheta: float) -> np.ndarray:
    """Node values of ω* = σ² ∂θ log g for ``g`` of shape ``(..., nθ)`` (see module docstring)."""
    logg = np.maximum(g, G_FLOOR)
    np.log(logg, out=logg)
    nt = logg.shape[-1]
    out = np.empty_like(logg)  # log g(θ+Δθ) − log g(θ−Δθ), periodic, without np.roll's two full copies
    np.subtract(logg[..., 2:], logg[..., :-2], out=out[..., 1:-1])
    out[..., 0] = logg[..., 1 % nt] - logg[..., -1]
    out[..., -1] = logg[..., 0] - logg[..., (nt - 2) % nt]
    del logg
    if np.ndim(sigma2) == 0:
        out *= sigma2
    else:
        out = sigma2 * out
    out /= 2 * dtheta
    return out


def omega_from_pair(g_up, g_down, sigma2, dtheta: float):
    """σ² (log g(θ+Δθ) − log g(θ−Δθ)) / (2Δθ) with the same floor as :func:`omega_from_g`."""
    return sigma2 * (np.log(np.maximum(g_up, G_FLOOR)) - np.log(np.maximum(g_down, G_FLOOR))) / (2 * dtheta)


class FieldKind(str, enum.Enum):
    """What a field's values mean (and so what its ``omega_nodes`` hold)."""

    #: g, the probability of reaching the goal before the walls without control (PDE, Monte Carlo
    #: or a bundle's copy); ``omega_nodes`` = ω* = σ² ∂θ log g.
    HIT_PROBABILITY = "hit_probability"
    #: p, the success probability of a fixed command policy (:func:`~srhc_pde.numerics.closedloop.closed_loop_field`);
    #: ``omega_nodes`` = the commanded rate at each node.
    CLOSED_LOOP = "closed_loop"
    #: p*, the best success probability over the commands, and ``policy``
    #: (:func:`~srhc_pde.numerics.policy.best_policy`); ``omega_nodes`` = the best command's rate.
    BEST_POLICY = "best_policy"


@dataclass(frozen=True)
class Field:
    """Node values of a probability on a grid, for one domain: g and ω*, or a closed-loop p, or p*
    and its policy (``kind``).

    Attributes
    ----------
    domain : Domain
    grid : Grid
    g : (nx, ny, nθ) float64
        Probability of reaching the goal before the walls, at every node.
    omega_nodes : (nx, ny, nθ) float64
        ω* at every node (rad/s).
    labels : (nx, ny) int8
        Node classes (``WALL``, ``INTERIOR``, ``GOAL``).
    meta : dict
        ``model``, ``scheme``, ``stats`` and other provenance (nothing that changes behaviour).
    policy : (nx, ny, nθ) int8, optional
        A command index per node (-1 off the interior): best-policy fields only.
    kind : FieldKind
        Default: ``BEST_POLICY`` with a policy, else ``HIT_PROBABILITY``.
    patch : Field, optional
        g on a finer grid around the goal (hit-probability fields, :mod:`srhc_pde.core.patch`);
        :meth:`probability` reads from it near the goal.
    method : str
        What computed the values: ``"pde"``, ``"montecarlo"``, ``"closed-loop"``, ``"max-success"``
        or ``"bundle"`` (a robot bundle's float32 copy).
    goal_value : float or None
        The constant value on the goal (1 for g), or None when the goal data vary (chained fields).
    goal_patch : GoalPatch, optional
        The spec of ``patch`` (both or neither).
    """

    domain: Domain
    grid: Grid
    g: np.ndarray
    omega_nodes: np.ndarray
    labels: np.ndarray
    meta: dict = field(default_factory=dict)
    policy: np.ndarray | None = None
    kind: FieldKind | None = None
    patch: "Field | None" = None
    method: str = "pde"
    goal_value: float | None = 1.0
    goal_patch: GoalPatch | None = None

    def __post_init__(self):
        kind = self.kind
        if kind is None:
            kind = FieldKind.BEST_POLICY if self.policy is not None else FieldKind.HIT_PROBABILITY
        kind = FieldKind(kind)
        if (kind is FieldKind.BEST_POLICY) != (self.policy is not None):
            raise ArgumentError(f"a {kind.value} field {'needs' if self.policy is None else 'has no'} policy")
        if self.patch is not None:
            if kind is not FieldKind.HIT_PROBABILITY or self.goal_value != 1.0:
                raise ArgumentError(f"goal patches refine g (hit-probability fields), not a {kind.value} field")
            if self.patch.patch is not None:
                raise ArgumentError("a goal patch has no patch of its own")
        if (self.patch is None) != (self.goal_patch is None):
            raise ArgumentError("a field has a goal patch and its spec (goal_patch), or neither")
        object.__setattr__(self, "kind", kind)

    @property
    def constant_sigma(self) -> float | None:
        """σ of the field's model when it is constant (rad/√s), None for a state-dependent σ."""
        sigma = self.meta.get("model", {}).get("sigma")
        return float(sigma) if isinstance(sigma, (int, float)) else None

    @property
    def stats(self) -> dict:
        """Solver statistics: ``unknowns``, ``iterations``, ``residual``, ``assembly_s``, ``setup_s``, ``solve_s``, …"""
        return self.meta.get("stats", {})

    # -- evaluation -------------------------------------------------------------------------
    def _states(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.ndim == 1 and q.shape == (3,):
            q = q[None, :]
        if q.ndim != 2 or q.shape[1] != 3:
            raise ArgumentError(f"states must be an (n, 3) array of (x mm, y mm, theta rad), got shape {q.shape}")
        return q

    def probability(self, q) -> np.ndarray:
        """g at states ``q`` ``(n, 3)`` (local frame: x mm, y mm, θ rad) → ``(n,)``; NaN rows give NaN.

        Elsewhere the value is interpolated bilinearly in (x, y) and by 4-point Lagrange
        interpolation in θ, where g varies fastest (measured against the Monte Carlo reference at
        the default resolution: RMS error 0.0059 → 0.0051 on left, 0.0070 → 0.0057 on right
        against linear in θ; straight, already at the reference's noise floor, 0.0033 → 0.0035).
        Within a cell of a wall or of the goal the value is read by looking ahead along the
        heading (:mod:`srhc_pde.core.lookahead`), so the boundary's Dirichlet values do not leak in.
        A field with a goal :attr:`patch` answers from it where the patch covers the state
        (:func:`srhc_pde.core.patch.covered`: two of this grid's steps inside its edge).
        """
        q = self._states(q)
        if self.patch is not None:
            use = covered(q[:, :2], self.patch, self.goal_patch, guard=2 * self.grid.h)
            if use.any():
                out = self._probability(q)
                out[use] = self.patch.probability(q[use])
                return out
        return self._probability(q)

    def _probability(self, q: np.ndarray) -> np.ndarray:
        out = np.clip(self.grid.interpolate(self.g, q, cubic_theta=True), 0.0, 1.0)
        pts = q[:, :2]
        inside = self.domain.contains(pts)
        in_goal = inside & self.domain.goal.contains(pts)
        edge = inside & ~in_goal & np.all(np.isfinite(q), axis=1)
        edge[edge] = needs_lookahead(self, q[edge])
        if edge.any():
            out[edge] = np.clip(lookahead(self, self.g, q[edge], self.goal_value), 0.0, 1.0)
        out[~inside] = 0.0
        if self.goal_value is not None:
            out[in_goal] = self.goal_value
        out[~np.all(np.isfinite(q), axis=1)] = np.nan
        return out

    def omega(self, q) -> np.ndarray:
        """ω* (rad/s) at states ``q`` ``(n, 3)`` → ``(n,)``; NaN outside D, 0 in the goal disc.

        Near walls and the goal (constant σ): σ² times the central difference in θ (step Δθ) of
        log of the boundary-aware g; elsewhere the interpolation of the node values (bilinear in
        x, y, linear in θ).
        Hit-probability fields only (the others command by their policy, :meth:`command`).
        """
        if self.kind is not FieldKind.HIT_PROBABILITY:
            raise ArgumentError(f"omega* is defined for hit-probability fields; this is a {self.kind.value} field")
        q = self._states(q)
        out = self.grid.interpolate(self.omega_nodes, q)
        pts = q[:, :2]
        inside = self.domain.contains(pts)
        in_goal = inside & self.domain.goal.contains(pts)
        if self.constant_sigma is not None:
            edge = inside & ~in_goal & np.all(np.isfinite(q), axis=1)
            edge[edge] = needs_lookahead(self, q[edge])
            if edge.any():
                out[edge] = self.omega_near_boundary(q[edge])
        out[~inside] = np.nan
        out[in_goal] = 0.0
        out[~np.all(np.isfinite(q), axis=1)] = np.nan
        return out

    def command(self, q) -> np.ndarray:
        """Best-policy fields: the command index at states ``q`` ``(n, 3)`` → ``(n,)``, -1 outside D.

        The command is the one of the best node of the state's cell: of the (up to) eight corner
        nodes (four positions × the two bracketing headings) that are interior, the one with the
        largest value. Commands are never blended, so the result is always in the finite set.
        """
        if self.policy is None:
            raise ArgumentError("this field has no policy (see srhc_pde.numerics.policy.best_policy)")
        q = self._states(q)
        gr = self.grid
        i, j, k = gr.cells(np.where(np.isfinite(q), q, 0.0))[:3]
        best_v = np.full(len(q), -np.inf)
        best_c = np.full(len(q), -1, dtype=np.int64)
        for di in (0, 1):
            for dj in (0, 1):
                for kk in (k, (k + 1) % gr.n_theta):
                    c = self.policy[i + di, j + dj, kk]
                    v = np.where(c >= 0, self.g[i + di, j + dj, kk], -np.inf)
                    better = v > best_v
                    best_v, best_c = np.where(better, v, best_v), np.where(better, c, best_c)
        best_c[~(self.domain.contains(q[:, :2]) & np.all(np.isfinite(q), axis=1))] = -1
        return best_c

    def omega_near_boundary(self, q: np.ndarray) -> np.ndarray:
        """ω* from the boundary-aware g at θ ± Δθ (constant σ), for states inside D near walls or the goal."""
        dth = self.grid.dtheta
        both = lookahead(self, self.g, np.vstack([q + [0.0, 0.0, dth], q - [0.0, 0.0, dth]]), self.goal_value)
        return omega_from_pair(both[: len(q)], both[len(q):], self.constant_sigma ** 2, dth)

    # -- files ------------------------------------------------------------------------------
    def save(self, path) -> Path:
        """Write the field to ``path`` (``.npz``, no pickle, atomic). Returns the path."""
        path = Path(path)
        meta = dict(self.meta)
        meta.update(
            method=self.method,
            goal_value=self.goal_value,
            format=FORMAT,
            format_version=FORMAT_VERSION,
            domain=self.domain.describe(),
            grid=self.grid.describe(),
            kind=self.kind.value,
            checksum=array_digest(b"", self._arrays()).hex(),
        )
        if self.patch is not None:
            meta["patch"] = {"domain": self.patch.domain.describe(), "grid": self.patch.grid.describe(),
                             "meta": {**self.patch.meta, "method": self.patch.method,
                                      "goal_patch": self.goal_patch.describe()}}
        payload = np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8)

        def write(tmp):
            write_npz(tmp, {"meta": payload, **self._arrays()})

        try:
            atomic_write(path, write)
        except OSError as exc:
            raise FieldFileError(f"{path}: cannot write field file ({exc.strerror or exc})") from None
        return path

    def _arrays(self) -> dict:
        """The arrays of the file, by their names in it."""
        arrays = {"g": self.g, "omega": self.omega_nodes, "labels": self.labels}
        if self.policy is not None:
            arrays["policy"] = self.policy
        if self.patch is not None:
            arrays.update({f"patch_{k}": v for k, v in self.patch._arrays().items()})
        return arrays

    @classmethod
    def load(cls, path) -> "Field":
        """Read a field written by :meth:`save`.

        Raises
        ------
        FieldFileError
            Missing, truncated, corrupted or foreign file (the message names the file).
        """
        path = Path(path)
        if not path.is_file():
            raise FieldFileError(f"{path}: field file not found")
        try:
            with zipfile.ZipFile(path) as zf:
                members = {n.removesuffix(".npy") for n in zf.namelist()}
                missing = {"g", "omega", "labels", "meta"} - members
                if missing:
                    raise FieldFileError(f"{path}: not a srhc-pde field file (missing {', '.join(sorted(missing))})")
                with zf.open("meta.npy") as fh:
                    meta = json.loads(read_npy(fh, max_bytes=1 << 24).tobytes().decode("utf-8"))
                if not isinstance(meta, dict) or meta.get("format") != FORMAT:
                    raise FieldFileError(f"{path}: not a srhc-pde field file (format "
                                         f"{meta.get('format') if isinstance(meta, dict) else None!r})")
                if meta.get("format_version") != FORMAT_VERSION:
                    raise FieldFileError(f"{path}: field format version {meta.get('format_version')!r}; this "
                                         f"version reads {FORMAT_VERSION}")
                try:
                    grid = Grid(**meta["grid"])
                    domain = Domain.from_description(meta["domain"])
                    kind = FieldKind(meta["kind"])
                    method, goal_value = str(meta.pop("method", "pde")), meta.pop("goal_value", 1.0)
                    if goal_value is not None:
                        goal_value = float(goal_value)
                    patch, goal_patch = meta.get("patch"), None
                    if patch is not None:
                        patch_grid, patch_domain = Grid(**patch["grid"]), Domain.from_description(patch["domain"])
                        if not isinstance(patch["meta"], dict):
                            raise TypeError("the patch's meta is not a table")
                        patch_meta = dict(patch["meta"])
                        patch_method = str(patch_meta.pop("method", "pde"))
                        goal_patch = GoalPatch.from_description(patch_meta.pop("goal_patch"))
                except (KeyError, TypeError, ValueError) as exc:
                    raise FieldFileError(f"{path}: bad field metadata ({exc})") from None
                shapes = {"g": grid.shape, "omega": grid.shape, "labels": grid.shape[:2], "policy": grid.shape}
                if patch is not None:
                    shapes.update(patch_g=patch_grid.shape, patch_omega=patch_grid.shape,
                                  patch_labels=patch_grid.shape[:2])
                    missing = {"patch_g", "patch_omega", "patch_labels"} - members
                    if missing:
                        raise FieldFileError(f"{path}: the goal patch's arrays are missing ({', '.join(sorted(missing))})")
                arrays = {}
                for name, shape in shapes.items():
                    if name in members:
                        with zf.open(f"{name}.npy") as fh:
                            arrays[name] = read_npy(fh, shape)
        except FieldFileError:
            raise
        except Exception as exc:  # whatever a damaged zip, compressed stream or .npy header raises
            raise FieldFileError(f"{path}: not a readable field file ({type(exc).__name__}: "
                                 f"{one_line(exc)})") from None
        if meta.get("checksum") != array_digest(b"", arrays).hex():
            raise FieldFileError(f"{path}: checksum mismatch: the file is corrupted")
        g, om, labels, policy = arrays["g"], arrays["omega"], arrays["labels"], arrays.get("policy")
        for key in ("format", "format_version", "domain", "grid", "checksum", "kind", "patch"):
            meta.pop(key, None)
        try:
            if patch is not None:
                patch = cls(patch_domain, patch_grid, arrays["patch_g"], arrays["patch_omega"], arrays["patch_labels"],
                            patch_meta, method=patch_method)
            return cls(domain, grid, g, om, labels, meta, policy, kind, patch, method, goal_value, goal_patch)
        except ArgumentError as exc:
            raise FieldFileError(f"{path}: {exc}") from None
