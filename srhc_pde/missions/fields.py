"""A mission's fields, ready to fly: the legs of its controller, solved or loaded from the cache.

:func:`mission_legs` turns a :class:`~srhc_pde.missions.mission.Mission` into controller legs (one field
per distinct domain, shared by the legs that use it); in ``max_success`` mode each leg then
carries the best policy over the profile's commands, chained backwards from the last leg
(:func:`best_policy_legs`). The closed-loop success fields of the quantized ω* controller,
chained the same way, are cached too (:func:`closed_loop_legs`).
"""

from __future__ import annotations

import os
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


def _chain(legs, profile, model, cache_dir, progress, chained, prefix: str, what: str, solve, extra=lambda i: (),
           pipeline=None, parallel=None):
    """Cached per-leg fields of ``solve(field, goal_value)``, last leg first (leg i's goal data
    are leg i+1's result when ``chained``, else 1); ``extra(i)``: more of leg i's key.

    When more than one leg is to be solved: ``pipeline(todo)`` (chained) is a
    :class:`_ChainPipeline` for the legs ``todo`` (in solve order), which solves them instead;
    ``parallel(todo)`` (unchained) yields their fields in that order, solved side by side (each
    stored as it comes, while the others solve)."""
    from concurrent.futures import ThreadPoolExecutor

    from ..numerics.assembly import SCHEME_REVISION

    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    out = [None] * len(legs)
    keys = [_chain_key(legs, i, chained, profile, model, *extra(i)) for i in range(len(legs))]
    paths = [_chain_path(cache, prefix, legs, i, keys[i]) for i in range(len(legs))]
    todo = [i for i in range(len(legs) - 1, -1, -1)
            if keys[i] not in keys[i + 1:] and not paths[i].is_file()]
    # started before the cache writer's thread, so that its processes are not forked while that writes
    pipe = pipeline(todo) if pipeline is not None and chained and len(todo) > 1 else None
    side = parallel(todo) if parallel is not None and not chained and len(todo) > 1 else None
    solved = zip(todo, side) if side is not None else iter(())

    def from_side(i):  # leg i's field from the side-by-side solves (None: not among them)
        for leg, pf in solved:
            if leg == i:
                return pf
        return None

    done: dict = {}  # key → field, for legs that share one (unchained legs of the same field)
    try:
        # entries are compressed and written on a thread while the next leg solves (zlib lets go of the GIL)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="srhc-cache-writer") as writer:
            for i in range(len(legs) - 1, -1, -1):
                last = i == len(legs) - 1 or not chained
                field, key, name = legs[i].field, keys[i], legs[i].field.domain.name
                if key in done:
                    out[i] = Leg(done[key], legs[i].pose, legs[i].name)
                    continue

                def make(field=field, i=i, name=name, key=key, last=last):
                    if progress:
                        progress(f"{what} for leg {i} ({name}, profile {profile.name})")
                    pf = from_side(i) if i in todo else None
                    if pf is None and pipe is not None:
                        pf = pipe.solve(i, legs[i].pose, None if last else out[i + 1])
                    elif pf is None:
                        pf = solve(field, 1.0 if last else chained_goal(legs[i], out[i + 1]))
                    pf.meta.update(cache_key=key, scheme_revision=SCHEME_REVISION)
                    return pf

                done[key] = pf = cached(paths[i], make, progress, f"leg {i} {what}", writer)
                out[i] = Leg(pf, legs[i].pose, legs[i].name)
    finally:
        if pipe is not None:
            pipe.close()
        if side is not None:
            side.close()
    return out


#: A chain worker's closed loops (:class:`_ChainPipeline`) by leg index: prepared, then solved.
_PREPARED: dict = {}
_SOLVED: dict = {}


def _assemble_closed_loop(i, field, profile, model, options):
    """Assemble leg i here; returns where its goal data are needed (its local states)."""
    from ..numerics.closedloop import prepare_closed_loop

    _PREPARED[i] = problem = prepare_closed_loop(field, profile, model, set_up=False, **options)
    return problem.goal_states


def _set_up_closed_loop(i) -> None:
    _PREPARED[i].set_up()


def _closed_loop_task(args):
    """One leg's closed loop alone (goal 1), for :func:`~srhc_pde.parallel.run_tasks`."""
    from ..numerics.closedloop import closed_loop_field

    field, profile, model, options = args
    return closed_loop_field(field, profile, model, **options)


def _finish_closed_loop(i, values) -> None:
    _SOLVED[i] = _PREPARED.pop(i).solve(values)


def _goal_values(i, pose, states, previous_pose):
    """Leg i's solved success at the goal states of the leg before it (placed at ``previous_pose``)."""
    return chained_goal(Leg(None, previous_pose), Leg(_SOLVED[i], pose))(states)


def _solved(i):
    return _SOLVED.pop(i)


class _ChainPipeline:
    """A chain's closed loops on two processes: leg i's system is assembled and its hierarchy set
    up on one while leg i + 1 solves on the other (the goal data enter only the right-hand side,
    :func:`~srhc_pde.numerics.closedloop.prepare_closed_loop`). As soon as leg i + 1 is solved its
    worker evaluates it at leg i's goal states and leg i solves, so the chain takes about a solve
    a leg instead of an assembly, a set-up and a solve; the fields are those solved in order,
    bitwise.

    ``order``: the legs to solve, last leg first; ``args(i)``: ``(field, profile, model, options)``
    to prepare leg i with; ``poses[i]``: its placement."""

    def __init__(self, order, args, poses):
        from concurrent.futures import ProcessPoolExecutor

        from ..parallel import one_thread_each

        self.order, self.args, self.poses = list(order), args, poses
        self.pools = [ProcessPoolExecutor(max_workers=1, initializer=one_thread_each) for _ in range(2)]
        self.slot = {i: k % 2 for k, i in enumerate(self.order)}
        self.prepared: dict = {}  # leg → futures of its assembly (its goal states) and its set-up
        self.finishing: dict = {}  # leg → future of its solve
        for i in self.order[:2]:
            self._prepare(i)

    def _prepare(self, i) -> None:
        self.slot.setdefault(i, 0)  # a leg not foreseen (its cache entry went away meanwhile)
        pool = self.pools[self.slot[i]]  # the goal states first, then the hierarchy's set-up
        self.prepared[i] = (pool.submit(_assemble_closed_loop, i, *self.args(i)), pool.submit(_set_up_closed_loop, i))

    def _finish(self, i, values) -> None:
        self.finishing[i] = self.pools[self.slot[i]].submit(_finish_closed_loop, i, values)

    def solve(self, i, pose, next_leg):
        """Leg i's closed-loop field, its goal data from ``next_leg`` (None: the last leg, goal 1)
        unless the pipeline solved that leg itself (then its solve is under way already)."""
        if i not in self.prepared:
            self._prepare(i)
        if i not in self.finishing:
            states = self.prepared[i][0].result()
            self._finish(i, 1.0 if next_leg is None else chained_goal(Leg(None, pose), next_leg)(states))
        pool = self.pools[self.slot[i]]
        j, values = i - 1, None
        if j in self.slot and j not in self.finishing:  # the leg before it: its goal data from this one's worker
            if j not in self.prepared:
                self._prepare(j)
            values = pool.submit(_goal_values, i, pose, self.prepared[j][0].result(), self.poses[j])
        result = pool.submit(_solved, i)
        k = self.order.index(i) if i in self.order else len(self.order)
        if k + 2 < len(self.order) and self.order[k + 2] not in self.prepared:
            self._prepare(self.order[k + 2])  # this worker prepares its next leg while the other one solves
        self.finishing.pop(i).result()  # an error in the solve is raised here
        self.prepared.pop(i)[1].result()
        if values is not None:
            self._finish(j, values.result())
        return result.result()

    def close(self) -> None:
        for pool in self.pools:
            pool.shutdown(cancel_futures=True)


def best_policy_legs(legs, profile, model, cache_dir=None, progress=None, chained: bool = True):
    """Best-policy fields for controller legs (cached), last leg first.

    With ``chained`` (a mission's max-success controller) leg i's goal data are leg i+1's optimal
    success probability, so ``out[i]`` is the best probability of finishing the mission from leg
    i; otherwise every leg has goal value 1 (the best probability of finishing that leg alone).
    The cache key covers the leg's field, the profile, the model, the scheme revision, the
    policy's clock (:data:`~srhc_pde.numerics.policy.POLICY_DISCOUNT`) and, when chained, every
    later leg's domain and placement.
    """
    from ..numerics.policy import best_policy

    return _chain(legs, profile, model, cache_dir, progress, chained, "best", "best policy",
                  lambda field, goal: best_policy(field, profile, model, goal_value=goal), extra=_best_key)


def best_policy_path(legs, i: int, profile, model, cache_dir=None, chained: bool = True) -> Path:
    """Where :func:`best_policy_legs` keeps leg i's best-policy field (whether it is there: is it
    solved already)."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    return _chain_path(cache, "best", legs, i, _chain_key(legs, i, chained, profile, model, *_best_key(i)))


def _best_key(i):
    """The best-policy fields' part of a leg's cache key beyond :func:`_chain_key`'s: the policy's clock."""
    from ..numerics.policy import POLICY_DISCOUNT

    return (("discount", POLICY_DISCOUNT),)


def closed_loop_legs(legs, profile, model, cache_dir=None, progress=None, chained: bool = True, workers: int = 1,
                     **solver_options):
    """Closed-loop success fields of the quantized ω* controller for controller legs (cached),
    last leg first: :func:`~srhc_pde.numerics.closedloop.mission_success_fields` when ``chained``
    (``out[i]``: the probability of finishing the mission from leg i), else each leg alone (goal
    value 1). Keyed as :func:`best_policy_legs`, and by ``solver_options`` (``h``, ``n_theta``,
    the solver's), which go to :func:`~srhc_pde.numerics.closedloop.closed_loop_field`.
    With ``workers`` ≥ 2 (and as many cores) a chain is solved on two processes, each leg's system
    prepared while the next leg solves (:class:`_ChainPipeline`), and legs alone on up to
    ``workers`` processes side by side; the same fields either way.
    """
    from ..numerics.closedloop import closed_loop_field

    def extra(i):  # the fields' own keys tell a best-policy field (its own policy flown) from the plain one
        later = legs[i:] if chained else legs[i:i + 1]
        return sorted(solver_options.items()), [[leg.field.meta.get("cache_key"), leg.field.policy is not None]
                                                for leg in later]

    from ..parallel import run_tasks

    def args(i):
        return legs[i].field, profile, model, solver_options

    def pipeline(todo):
        return _ChainPipeline(todo, args, [leg.pose for leg in legs])

    def parallel(todo):
        return run_tasks(_closed_loop_task, [args(i) for i in todo], workers)

    return _chain(legs, profile, model, cache_dir, progress, chained, "closed", "closed loop",
                  lambda field, goal: closed_loop_field(field, profile, model, goal_value=goal, **solver_options),
                  extra, *((pipeline, parallel) if min(workers, os.cpu_count() or 1) >= 2 else (None, None)))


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
