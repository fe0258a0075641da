"""Evaluate a mission end to end: fields, closed-loop success probabilities, simulations, figures.

:func:`evaluate_mission` is what ``srhc-pde mission`` runs (and ``make demo``): it solves or
loads the legs' fields, computes the implemented controller's success probability by the
closed-loop PDE (per leg and chained over the mission), simulates the mission by Monte Carlo
with the feedback sampled at the mission's rate and continuously, simulates the pure-pursuit
baseline, and writes the figures and a summary (Markdown and JSON) to the output directory.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..numerics.closedloop import extrapolated_success
from ..montecarlo.missionsim import simulate_mission
from ..core.controller import SwitchingController
from ..core.files import staged_files
from .mission import Mission, leg_starts
from .fields import closed_loop_legs, mission_legs
from ..core.purepursuit import PurePursuitController

__all__ = ["evaluate_mission", "summary_markdown", "leg_success_pde", "mission_success_pde", "mission_monte_carlo"]


def leg_success_pde(legs, profile, model, starts, cache_dir=None, workers: int = 1, **grid) -> list[float]:
    """Each leg's closed-loop success probability (PDE) from its start state, the leg alone:
    the quantized ω* controller, or a best-policy leg's own policy. One solve per distinct field,
    cached (:func:`~srhc_pde.missions.fields.closed_loop_legs`, on up to ``workers`` processes);
    ``grid`` (``h``, ``n_theta``) solves it on another grid
    (:func:`~srhc_pde.numerics.closedloop.closed_loop_field`)."""
    solved = closed_loop_legs(legs, profile, model, cache_dir, chained=False, workers=workers, **grid)
    return [float(leg.field.probability(np.asarray(q)[None])[0]) for leg, q in zip(solved, starts)]


def mission_success_pde(legs, profile, model, start_local, cache_dir=None, workers: int = 1, **grid) -> float:
    """The whole mission's closed-loop success probability (PDE, legs chained) from leg 0's local
    start state; for chained best-policy legs that is p* itself. The chained fields are cached
    (:func:`~srhc_pde.missions.fields.closed_loop_legs`, on two processes with ``workers`` ≥ 2);
    ``grid`` as in :func:`leg_success_pde`."""
    q = np.asarray(start_local)[None]
    if legs[0].field.policy is not None:
        return float(legs[0].field.probability(q)[0])
    return float(closed_loop_legs(legs, profile, model, cache_dir, workers=workers, **grid)[0].field.probability(q)[0])


def mission_monte_carlo(controller, legs, model, start, runs: int, hold_s: float, seed: int = 0,
                        continuous_runs: int | None = None, say=None, **options):
    """Monte Carlo of the mission with ``controller`` in the loop, feedback every ``hold_s`` and
    continuous (seeds ``seed`` and ``seed + 1``); ``options`` go to
    :func:`~srhc_pde.montecarlo.missionsim.simulate_mission`. Returns ``(sampled, continuous)`` MissionRuns."""
    say = say or (lambda m: None)
    say(f"Monte Carlo: {runs} runs at {1 / hold_s:g} Hz feedback")
    sampled = simulate_mission(controller, legs, model, start, runs, hold_s=hold_s, seed=seed, **options)
    n_cont = runs if continuous_runs is None else continuous_runs
    say(f"Monte Carlo: {n_cont} runs with continuous feedback")
    options.pop("record", None)
    continuous = simulate_mission(controller, legs, model, start, n_cont, hold_s=None, seed=seed + 1, **options)
    return sampled, continuous


def evaluate_mission(mission: Mission, out_dir, runs: int = 1000, continuous_runs: int | None = None,
                     seed: int = 0, workers: int = 1, cache_dir=None, progress=None, scheduler=None,
                     closed_loop_h: float | None = None, mcap: bool = False) -> dict:
    """Run the whole evaluation and write ``out_dir/{summary.md, summary.json, figure5.png, fan.png,
    fan_pure_pursuit.png}`` (together at the end, or not at all).

    Parameters
    ----------
    mission : Mission
    out_dir : path
        Created if missing.
    runs : int
        Monte Carlo runs for the sampled-feedback controller and for pure pursuit.
    continuous_runs : int, optional
        Runs with continuous feedback (default ``runs``).
    seed, workers
        Monte Carlo seed and processes.
    scheduler : str or distributed.Client, optional
        Run the Monte Carlo on a Dask cluster instead of local processes.
    cache_dir : path, optional
        Field cache (default: :func:`srhc_pde.missions.cache.default_cache_dir`).
    progress : callable, optional
        Called with one-line messages.
    closed_loop_h : float, optional
        Grid spacing (mm) of the closed-loop PDE predictions, default the fields' own; finer is
        more accurate near walls (first order in h) at about 1/h² the cost
        (:func:`~srhc_pde.numerics.closedloop.closed_loop_field`). At most 2/3 of the fields' (one h for
        all legs, quantized ω*), the predictions on the fields' grid are solved too and both
        extrapolated to h → 0 (:func:`~srhc_pde.numerics.closedloop.extrapolated_success`;
        ``pde_extrapolated``).

    Returns
    -------
    dict
        Everything in ``summary.json``.
    """
    from ..plots import plot_mission_fan, plot_mission_run

    say = progress or (lambda m: None)
    out = Path(out_dir)
    if not out.parent.is_dir():
        raise FileNotFoundError(f"{out}: its parent directory {out.parent} does not exist")
    if mcap:
        from ..viz.scene import foxglove_sdk

        foxglove_sdk()
    t0 = time.perf_counter()
    legs = mission_legs(mission, cache_dir=cache_dir, progress=say)
    ctrl = SwitchingController(legs, mission.profile)
    if mission.mode == "max_success":  # the PDE numbers below are then p* itself
        say("max-success mode: the legs carry their best policies")
    hold = 1.0 / mission.feedback_hz
    starts = leg_starts(mission, legs)

    grid = {} if closed_loop_h is None else {"h": closed_loop_h}
    say("closed-loop success probability (PDE), per leg and chained"
        + ("" if closed_loop_h is None else f", on grids of h = {closed_loop_h:g} mm"))
    per_leg = leg_success_pde(legs, mission.profile, mission.model, starts, cache_dir, workers, **grid)
    p_mission = mission_success_pde(legs, mission.profile, mission.model, starts[0], cache_dir, workers, **grid)
    extrapolated = _extrapolated(mission, legs, starts, closed_loop_h, per_leg, p_mission, say, cache_dir)
    mc_sampled, mc_cont = mission_monte_carlo(ctrl, legs, mission.model, mission.start, runs, hold, seed,
                                              continuous_runs, say, workers=workers, scheduler=scheduler, record=50)
    n_cont = len(mc_cont.success)
    say(f"Monte Carlo: pure-pursuit baseline, {runs} runs at {mission.feedback_hz:g} Hz")
    pp = PurePursuitController(legs, mission.profile, v=mission.model.v)
    mc_pp = simulate_mission(pp, legs, mission.model, mission.start, runs, hold_s=hold, seed=seed + 2,
                             workers=workers, record=50, scheduler=scheduler)

    n_legs = len(legs)

    def leg_rates(r):
        return [float(np.mean(r.legs_done > i)) for i in range(n_legs)]

    def mc(r, n):
        return {"runs": n, "success": r.p, "ci95": [r.low, r.high], "undecided": r.undecided,
                "legs_completed": leg_rates(r)}

    summary = {
        "mission": mission.name,
        "mode": mission.mode,
        "source": mission.source,
        "profile": mission.profile.name,
        "model": mission.model.describe(),
        "feedback_hz": mission.feedback_hz,
        "legs": [{"index": i, "domain": leg.field.domain.name, "pose": [leg.pose.x, leg.pose.y, leg.pose.phi],
                  "grid": leg.field.grid.describe(), "scheme": leg.field.meta.get("scheme"),
                  "pde_success": per_leg[i]} for i, leg in enumerate(legs)],
        "pde_mission_success": p_mission,
        "pde_closed_loop_h": closed_loop_h,
        "pde_extrapolated": extrapolated,
        "srhc_sampled": mc(mc_sampled, runs),
        "srhc_continuous": mc(mc_cont, n_cont),
        "pure_pursuit_sampled": mc(mc_pp, runs),
        "seed": seed,
        "wall_s": None,
    }
    wps = mission.waypoints
    ok = np.flatnonzero(mc_sampled.success[: len(mc_sampled.trajectories)])
    shown = int(ok[0]) if len(ok) else 0
    with staged_files(out) as stage:  # the figures and summaries appear together, or not at all
        if mc_sampled.trajectories:
            plot_mission_run(legs, wps, mc_sampled.trajectories[shown], mission.profile, stage / "figure5.png",
                             title=f"{mission.name}: simulated run {shown} at {mission.feedback_hz:g} Hz "
                                   f"({'success' if mc_sampled.success[shown] else 'failure'})")
            plot_mission_fan(legs, wps, mc_sampled.trajectories, mc_sampled.success, stage / "fan.png",
                             title=f"SRHC, {len(mc_sampled.trajectories)} runs at {mission.feedback_hz:g} Hz")
            plot_mission_fan(legs, wps, mc_pp.trajectories, mc_pp.success, stage / "fan_pure_pursuit.png",
                             title=f"pure pursuit, {len(mc_pp.trajectories)} runs at {mission.feedback_hz:g} Hz")
        if mcap:
            from ..viz.mcapfile import write_scene_mcap

            say("writing mission.mcap")
            t1 = time.perf_counter()
            write_scene_mcap(stage / "mission.mcap", legs, mission.profile, mc_sampled.trajectories,
                             mc_sampled.success, waypoints_mm=wps)
            summary["mcap_s"] = time.perf_counter() - t1
        summary["wall_s"] = time.perf_counter() - t0
        (stage / "summary.json").write_text(json.dumps(summary, indent=1))
        (stage / "summary.md").write_text(summary_markdown(summary))
    return summary


def _extrapolated(mission, legs, starts, closed_loop_h, per_leg, p_mission, say, cache_dir=None) -> dict | None:
    """With a closed-loop grid at most 2/3 of the fields' (one h for all legs, quantized ω*): the
    predictions on the fields' grid too and both extrapolated to h → 0
    (:func:`~srhc_pde.numerics.closedloop.extrapolated_success`); else None."""
    hs = {leg.field.grid.h for leg in legs}
    if closed_loop_h is None or mission.mode == "max_success" or len(hs) != 1 or not closed_loop_h <= min(hs) / 1.5:
        return None  # (a ratio under 1.5 would amplify what is not first order in h by more than 2)
    h0 = hs.pop()
    say(f"closed-loop success probability (PDE) on the fields' grid (h = {h0:g} mm), to extrapolate to h -> 0")
    legs0 = leg_success_pde(legs, mission.profile, mission.model, starts, cache_dir)
    mission0 = mission_success_pde(legs, mission.profile, mission.model, starts[0], cache_dir)
    return {"from_h": [h0, closed_loop_h], "fields_grid_mission_success": mission0, "fields_grid_legs": legs0,
            "mission_success": float(extrapolated_success(p_mission, mission0, closed_loop_h, h0)),
            "legs": [float(v) for v in extrapolated_success(per_leg, legs0, closed_loop_h, h0)]}


def summary_markdown(s: dict) -> str:
    """The summary table of :func:`evaluate_mission` as Markdown."""
    def ci(d):
        return f"{d['success']:.3f} [{d['ci95'][0]:.3f}, {d['ci95'][1]:.3f}] ({d['runs']} runs)"

    def und(d):
        return str(d.get("undecided", 0))

    cl_grid = "" if s.get("pde_closed_loop_h") is None else f", h = {s['pde_closed_loop_h']:g} mm"
    ex = s.get("pde_extrapolated")
    lines = [f"# Mission {s['mission']}", "",
             f"Profile `{s['profile']}`, model v = {s['model']['v']:g} mm/s, sigma = {s['model']['sigma']}, "
             f"feedback {s['feedback_hz']:g} Hz.", "",
             "| controller | success (95 % CI) | undecided at the horizon | legs completed (fraction of runs) |",
             "|---|---|---|---|",
             f"| SRHC, {s['feedback_hz']:g} Hz feedback (Monte Carlo) | {ci(s['srhc_sampled'])} | "
             f"{und(s['srhc_sampled'])} | " + ", ".join(f"{v:.3f}" for v in s["srhc_sampled"]["legs_completed"]) + " |",
             f"| SRHC, continuous feedback (Monte Carlo) | {ci(s['srhc_continuous'])} | {und(s['srhc_continuous'])} | "
             + ", ".join(f"{v:.3f}" for v in s["srhc_continuous"]["legs_completed"]) + " |",
             f"| SRHC, continuous feedback (closed-loop PDE, chained{cl_grid}) | {s['pde_mission_success']:.3f} | | |",
             *([] if not ex else [f"| SRHC, continuous feedback (closed-loop PDE, chained, extrapolated to h -> 0 from "
                                  f"h = {ex['from_h'][0]:g} and {ex['from_h'][1]:g} mm) | {ex['mission_success']:.3f} | | |"]),
             f"| pure pursuit, {s['feedback_hz']:g} Hz (Monte Carlo) | {ci(s['pure_pursuit_sampled'])} | "
             f"{und(s['pure_pursuit_sampled'])} | "
             + ", ".join(f"{v:.3f}" for v in s["pure_pursuit_sampled"]["legs_completed"]) + " |",
             "", "| leg | domain | closed-loop PDE success from its start |" + (" extrapolated to h -> 0 |" if ex else ""),
             "|---|---|---|" + ("---|" if ex else "")]
    lines += [f"| {leg['index']} | {leg['domain']} | {leg['pde_success']:.4f} |"
              + (f" {ex['legs'][leg['index']]:.4f} |" if ex else "") for leg in s["legs"]]
    lines += ["", "Undecided runs are still inside a leg's domain at the Monte Carlo horizon; they count as "
              "failures in the success rate.", "", "Figures: `figure5.png` (one run: path, motor gains, x, y, theta), `fan.png` and "
              "`fan_pure_pursuit.png` (50 runs each).", ""]
    return "\n".join(lines)
