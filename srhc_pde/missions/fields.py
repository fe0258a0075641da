"""A mission's fields, ready to fly: the legs of its controller, solved or loaded from the cache.

:func:`mission_legs` turns a :class:`~srhc_pde.missions.mission.Mission` into controller legs (one field
per distinct domain, shared by the legs that use it); in ``max_success`` mode each leg then
carries the best policy over the profile's commands, chained backwards from the last leg
(:func:`best_policy_legs`). The closed-loop success fields of the quantized ω* controller,
chained the same way, are cached too (:func:`closed_loop_legs`).
"""

from __future__ import annotations

from pathlib import Path

from .cache import (
    cache_key,
    cached,
    cached_field,
    default_cache_dir,
    field_cache_path,
    solve_cached,
)
from ..core.legs import Leg, chained_goal
from ..core.controller import MODES
from ..core.errors import MissionError

__all__ = ["mission_legs", "best_policy_legs", "best_policy_path", "closed_loop_legs", "solve_mission_fields"]


def _solve_task(args):
    domain, model, h, n_theta = args
    return solve_cached(domain, model, h, n_theta)


def solve_mission_fields(mission, workers: int = 1, scheduler=None, cache_dir=None, progress=None) -> dict:
    """Solve every distinct field of ``mission`` that the cache lacks, in parallel: on ``workers``
    local processes or on a Dask cluster (``scheduler``, the ``cluster`` extra), and store them.

    Returns ``{domain name: {"cached": bool, "total_s": solve wall time or None}}``.
    """
    from ..parallel import run_tasks

    say = progress or (lambda m: None)
    h, n_theta = mission.resolution
    todo, out, seen = [], {}, set()
    for leg in mission.legs:
        if leg.domain.digest() in seen:
            continue
        seen.add(leg.domain.digest())
        path = field_cache_path(leg.domain, mission.model, h, n_theta, cache_dir)
        out[leg.domain.name] = {"cached": path.is_file(), "total_s": None}
        if not path.is_file():
            todo.append((path, (leg.domain, mission.model, h, n_theta)))
    if todo:
        say(f"solving {len(todo)} fields on {'the Dask cluster' if scheduler else f'{max(1, workers)} process(es)'}")
    for (path, job), field in zip(todo, run_tasks(_solve_task, [job for _, job in todo], workers, scheduler)):
        st = field.stats
        out[job[0].name]["total_s"] = float(st.get("assembly_s", 0) + st.get("setup_s", 0) + st.get("solve_s", 0))
        cached(path, lambda field=field: field)
        say(f"field {job[0].name}: {st['unknowns']:,} unknowns in {out[job[0].name]['total_s']:.1f} s")
    return out


def _chain_key(legs, i: int, chained: bool, profile, model, *extra) -> str:
    """Cache key of leg i's policy-dependent field: the leg's field, the profile, the model, the
    scheme revision, ``extra`` and, when chained, every leg from i on (domain, grid, placement)."""
    from ..numerics.assembly import SCHEME_REVISION

    field = legs[i].field
    last = i == len(legs) - 1 or not chained
    tail = [] if last else [[leg.field.domain.digest(), leg.field.grid.describe(), leg.pose.x, leg.pose.y,
                             leg.pose.phi] for leg in legs[i:]]
    return cache_key([field.domain.digest(), field.grid.describe(), field.meta.get("scheme"), model.describe(),
                      profile.describe(), tail, SCHEME_REVISION, *extra])


def _chain_path(cache: Path, prefix: str, legs, i: int, key: str) -> Path:
    return cache / f"{prefix}-{legs[i].field.domain.name}-{key}.npz"


def _chain(legs, profile, model, cache_dir, progress, chained, prefix: str, what: str, solve, extra=lambda i: ()):
    """Cached per-leg fields of ``solve(field, goal_value)``, last leg first (leg i's goal data
    are leg i+1's result when ``chained``, else 1); ``extra(i)``: more of leg i's key."""
    from concurrent.futures import ThreadPoolExecutor

    from ..numerics.assembly import SCHEME_REVISION

    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    out = [None] * len(legs)
    done: dict = {}  # key → field, for legs that share one (unchained legs of the same field)
    # entries are compressed and written on a thread while the next leg solves (zlib lets go of the GIL)
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="srhc-cache-writer") as writer:
        for i in range(len(legs) - 1, -1, -1):
            last = i == len(legs) - 1 or not chained
            goal = 1.0 if last else chained_goal(legs[i], out[i + 1])
            field = legs[i].field
            key = _chain_key(legs, i, chained, profile, model, *extra(i))
            name = field.domain.name
            if key in done:
                out[i] = Leg(done[key], legs[i].pose, legs[i].name)
                continue

            def make(field=field, goal=goal, i=i, name=name, key=key):
                if progress:
                    progress(f"{what} for leg {i} ({name}, profile {profile.name})")
                pf = solve(field, goal)
                pf.meta.update(cache_key=key, scheme_revision=SCHEME_REVISION)
                return pf

            done[key] = pf = cached(_chain_path(cache, prefix, legs, i, key), make, progress, f"leg {i} {what}", writer)
            out[i] = Leg(pf, legs[i].pose, legs[i].name)
    return out


def best_policy_legs(legs, profile, model, cache_dir=None, progress=None, chained: bool = True):
    """Best-policy fields for controller legs (cached), last leg first.

    With ``chained`` (a mission's max-success controller) leg i's goal data are leg i+1's optimal
    success probability, so ``out[i]`` is the best probability of finishing the mission from leg
    i; otherwise every leg has goal value 1 (the best probability of finishing that leg alone).
    The cache key covers the leg's field, the profile, the model, the scheme revision and, when
    chained, every later leg's domain and placement.
    """
    from ..numerics.policy import best_policy

    return _chain(legs, profile, model, cache_dir, progress, chained, "best", "best policy",
                  lambda field, goal: best_policy(field, profile, model, goal_value=goal))


def best_policy_path(legs, i: int, profile, model, cache_dir=None, chained: bool = True) -> Path:
    """Where :func:`best_policy_legs` keeps leg i's best-policy field (whether it is there: is it
    solved already)."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return _chain_path(cache, "best", legs, i, _chain_key(legs, i, chained, profile, model))


def closed_loop_legs(legs, profile, model, cache_dir=None, progress=None, chained: bool = True, **solver_options):
    """Closed-loop success fields of the quantized ω* controller for controller legs (cached),
    last leg first: :func:`~srhc_pde.numerics.closedloop.mission_success_fields` when ``chained``
    (``out[i]``: the probability of finishing the mission from leg i), else each leg alone (goal
    value 1). Keyed as :func:`best_policy_legs`, and by ``solver_options`` (``h``, ``n_theta``,
    the solver's), which go to :func:`~srhc_pde.numerics.closedloop.closed_loop_field`.
    """
    from ..numerics.closedloop import closed_loop_field

    def extra(i):  # the fields' own keys tell a best-policy field (its own policy flown) from the plain one
        later = legs[i:] if chained else legs[i:i + 1]
        return sorted(solver_options.items()), [[leg.field.meta.get("cache_key"), leg.field.policy is not None]
                                                for leg in later]

    return _chain(legs, profile, model, cache_dir, progress, chained, "closed", "closed loop",
                  lambda field, goal: closed_loop_field(field, profile, model, goal_value=goal, **solver_options),
                  extra)


def mission_legs(mission, cache_dir=None, progress=None, mode: str | None = None):
    """The controller legs of a mission (fields solved or loaded from the cache), one per leg.

    With ``mode="max_success"`` (default: the mission's mode) each leg's field also carries the
    best policy over the profile's commands, chained backwards from the last leg (leg i's goal
    data are leg i+1's optimal success probability; :func:`best_policy_legs`).
    """
    mode = mission.mode if mode is None else mode
    if mode not in MODES:
        raise MissionError(f"unknown mode {mode!r}; valid modes: {', '.join(MODES)}")
    h, n_theta = mission.resolution
    fields: dict[str, object] = {}
    legs = []
    for i, leg in enumerate(mission.legs):
        key = leg.domain.digest()
        if key not in fields:
            fields[key] = cached_field(leg.domain, mission.model, h, n_theta, cache_dir, progress)
        legs.append(Leg(fields[key], leg.pose, f"{i}:{leg.domain.name}"))
    if mode == "max_success":
        legs = best_policy_legs(legs, mission.profile, mission.model, cache_dir, progress)
    return legs
