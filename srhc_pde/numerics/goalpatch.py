"""A goal patch's region and edge data (shapely): the pieces of a patched solve.

P is the part of D ∩ S that holds the goal (S the regular polygon of :data:`~srhc_pde.core.patch.SIDES`
sides and radius R + margin around it, :class:`~srhc_pde.core.patch.GoalPatch`); where the chain
leaves P through S's edge it takes the enclosing field's value there, at D's walls 0.
"""

from __future__ import annotations

import numpy as np

from ..core.domain import Domain
from ..core.errors import ArgumentError
from ..core.geometry import Region
from ..core.patch import SIDES, GoalPatch
from .assembly import small_pages

__all__ = ["patch_domain", "edge_values", "patch_start"]

#: How far (mm) a state may be off D's walls and still count as on them (segment crossings are
#: exact to round-off, far below this).
EDGE_TOL = 1e-6


def patch_domain(domain: Domain, spec: GoalPatch) -> Domain:
    """P: the part of D ∩ S that holds the goal, with D's goal (named ``<name>-goal-patch``)."""
    cx, cy = domain.goal.center
    import shapely  # (here: a field solve without a patch does not load GEOS, 4 MB)

    disc = shapely.Point(cx, cy).buffer(spec.radius(domain), quad_segs=SIDES // 4)
    inter = shapely.Polygon(domain.region.outer, list(domain.region.holes)).intersection(disc)
    parts = [g for g in getattr(inter, "geoms", [inter]) if isinstance(g, shapely.Polygon) and g.area > 0]
    goal = shapely.Point(cx, cy)
    part = next((g for g in parts if g.contains(goal)), None)
    if part is None:  # the goal's centre is inside D, so this would be a shapely failure
        raise ArgumentError(f"domain {domain.name!r}: the goal patch disc does not contain the goal")
    region = Region(np.array(part.exterior.coords[:-1]), tuple(np.array(i.coords[:-1]) for i in part.interiors))
    return Domain(f"{domain.name}-goal-patch", region, domain.goal)


def edge_values(field):
    """The patch's wall data: ``field``'s g where the chain leaves the patch through S's edge (or
    beyond it), 0 on D's walls.

    Returns a callable of states ``(m, 3)`` → ``(m,)`` for
    :class:`~srhc_pde.numerics.assembly.Discretization`'s ``wall_value``.
    """
    def value(states: np.ndarray) -> np.ndarray:
        out = np.clip(field.probability(states), 0.0, 1.0)  # 0 outside D
        out[field.domain.region.distance_to_boundary(states[:, :2]) <= EDGE_TOL] = 0.0
        return out

    return value


def patch_start(field, grid, unknowns: np.ndarray) -> np.ndarray:
    """The patch solve's first iterate: ``field``'s g at the patch ``grid``'s ``unknowns`` (flat
    node numbers, in the system's order), bilinear in (x, y) and linear in θ
    (:meth:`~srhc_pde.core.grid.Grid.resample`).

    Only the solve's starting point, so not :meth:`~srhc_pde.core.field.Field.probability`'s
    finer interpolation (its look-ahead near walls cost 2.9 s for the left patch's 3.7 M
    unknowns)."""
    with small_pages():  # (fresh arrays written once: assembly.small_pages)
        out = field.grid.resample(field.g, grid, unknowns)
        return np.clip(out, 0.0, 1.0, out=out)
