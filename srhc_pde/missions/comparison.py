"""The controllers side by side on a mission: what the robot's commands allow, and how close ω* comes.

For each robot profile (the mission's, and any others given) :func:`compare_controllers`
reports, per leg (that leg alone, from its start state) and for the whole mission (legs chained):

- ``p_star``: the optimal success probability over the profile's commands (policy iteration,
  :func:`~srhc_pde.numerics.policy.best_policy`);
- ``omega_pde``: the quantized ω* controller's success probability by the closed-loop PDE;
- ``omega_mc_sampled`` / ``omega_mc_continuous``: the same controller by Monte Carlo, feedback
  at the mission's rate and continuous;
- ``best_mc_sampled`` / ``best_mc_continuous``: the max-success controller by Monte Carlo.

p* and ``best_mc_continuous`` estimate the same number (the grid policy approximates the optimal
feedback); ``omega_pde`` and ``omega_mc_continuous`` likewise. Fields are cached as in
:func:`~srhc_pde.missions.fields.mission_legs`.
"""

from __future__ import annotations

import dataclasses

from ..core.controller import SwitchingController
from ..core.feedback import CommandFeedback
from .mission import Mission, leg_starts
from .evaluation import leg_success_pde, mission_monte_carlo, mission_success_pde
from ..montecarlo.fieldestimate import hit_probability_mc
from .fields import best_policy_legs, mission_legs

__all__ = ["compare_controllers", "comparison_markdown", "COLUMNS"]

#: Row keys of the comparison, with the table headings.
COLUMNS = (("p_star", "p* (optimal, PDE)"), ("omega_pde", "ω* quantized, PDE"),
           ("omega_mc_sampled", "ω* quantized, MC {hz} Hz"), ("omega_mc_continuous", "ω* quantized, MC continuous"),
           ("best_mc_sampled", "max-success, MC {hz} Hz"), ("best_mc_continuous", "max-success, MC continuous"))


def _mc_leg(result) -> dict:
    return {"p": float(result.p[0]), "ci95": [float(result.low[0]), float(result.high[0])],
            "undecided": int(result.undecided[0])}


def _mc_mission(runs) -> dict:
    return {"p": runs.p, "ci95": [runs.low, runs.high], "undecided": runs.undecided}


def compare_controllers(mission: Mission, profiles=(), runs: int = 1000, seed: int = 0, workers: int = 1,
                        cache_dir=None, progress=None, scheduler=None, t_max: float | None = None) -> dict:
    """Compare the controllers on ``mission`` for its profile and each of ``profiles``.

    Parameters
    ----------
    mission : Mission
    profiles : sequence of RobotProfile
        Further profiles (the mission's own comes first; duplicates by name are skipped).
    runs : int
        Monte Carlo runs per controller, feedback mode and leg (and for the mission).
    seed, workers, cache_dir, progress, scheduler
        As for :func:`~srhc_pde.missions.evaluation.evaluate_mission`.
    t_max : float, optional
        Monte Carlo horizon for the whole mission, s (default that of
        :func:`~srhc_pde.montecarlo.missionsim.simulate_mission`); runs still going then count as failures
        and are reported as ``undecided`` (a controller that circles without reaching the goal).

    Returns
    -------
    dict
        ``{"runs", "feedback_hz", "t_max", "profiles": [{"profile", "notes", "legs": [row, ...],
        "mission": row}]}``
        with the row keys of :data:`COLUMNS` (Monte Carlo entries ``{"p", "ci95", "undecided"}``).
    """
    say = progress or (lambda m: None)
    hold = 1.0 / mission.feedback_hz
    seen, todo = set(), []
    for prof in (mission.profile, *profiles):
        if prof.name not in seen:
            seen.add(prof.name)
            todo.append(prof)
    out = {"runs": int(runs), "feedback_hz": mission.feedback_hz, "t_max": t_max, "profiles": []}
    for k, prof in enumerate(todo):
        m = dataclasses.replace(mission, profile=prof)
        model = m.model
        base = mission_legs(m, cache_dir=cache_dir, progress=say, mode="omega")
        say(f"profile {prof.name}: best policies, each leg alone and chained over the mission")
        alone = best_policy_legs(base, prof, model, cache_dir, say, chained=False)
        chained = best_policy_legs(base, prof, model, cache_dir, say, chained=True)
        starts = leg_starts(m, base)
        omega_pde = leg_success_pde(base, prof, model, starts, cache_dir)
        rows = []
        for i, leg in enumerate(base):
            q = starts[i][None]
            dom = leg.field.domain
            say(f"profile {prof.name}: leg {i} ({dom.name}), closed loop by Monte Carlo")
            row = {"index": i, "domain": dom.name, "p_star": float(alone[i].field.probability(q)[0]),
                   "omega_pde": omega_pde[i]}
            for key, fld in (("omega", leg.field), ("best", alone[i].field)):
                fb = CommandFeedback(fld, prof)
                for mode, h in (("sampled", hold), ("continuous", None)):
                    r = hit_probability_mc(dom, model, q, runs, feedback=fb, hold_s=h, seed=seed + 100 * k + 10 * i,
                                           workers=workers, scheduler=scheduler)
                    row[f"{key}_mc_{mode}"] = _mc_leg(r)
            rows.append(row)
        say(f"profile {prof.name}: the whole mission")
        mission_row = {"p_star": mission_success_pde(chained, prof, model, starts[0], cache_dir),
                       "omega_pde": mission_success_pde(base, prof, model, starts[0], cache_dir)}
        for key, legs in (("omega", base), ("best", chained)):
            sampled, continuous = mission_monte_carlo(
                SwitchingController(legs, prof), legs, model, mission.start, runs, hold, seed + 100 * k + 98,
                workers=workers, scheduler=scheduler, t_max=t_max, chunk=250)
            mission_row[f"{key}_mc_sampled"] = _mc_mission(sampled)
            mission_row[f"{key}_mc_continuous"] = _mc_mission(continuous)
        out["profiles"].append({"profile": prof.name, "notes": prof.notes, "legs": rows, "mission": mission_row})
    return out


def comparison_markdown(doc: dict, heading: str = "##") -> str:
    """The comparison as Markdown tables, one per profile."""
    hz = f"{doc['feedback_hz']:g}"

    def cell(v):
        if isinstance(v, dict):
            und = f" ({v['undecided']} undecided)" if v.get("undecided") else ""
            return f"{v['p']:.3f} [{v['ci95'][0]:.3f}, {v['ci95'][1]:.3f}]{und}"
        return f"{v:.4f}"

    L = []
    for p in doc["profiles"]:
        L += [f"{heading} Profile `{p['profile']}`", "", p["notes"], "",
              "| leg | " + " | ".join(title.format(hz=hz) for _, title in COLUMNS) + " |",
              "|---|" + "---|" * len(COLUMNS)]
        for r in p["legs"]:
            L.append(f"| {r['index']} {r['domain']} | " + " | ".join(cell(r[key]) for key, _ in COLUMNS) + " |")
        L.append("| **mission** | " + " | ".join(cell(p["mission"][key]) for key, _ in COLUMNS) + " |")
        L.append("")
    horizon = "the default horizon" if doc.get("t_max") is None else f"a {doc['t_max']:g} s horizon"
    L += [f"Legs alone from their start states, the mission chained. Monte Carlo: {doc['runs']} runs per entry, "
          f"95 % Wilson intervals, {horizon} (runs still going then are failures, counted as undecided). p* and the max-success controller's continuous-feedback Monte Carlo estimate the "
          "same number, as do the quantized-omega* PDE and its continuous-feedback Monte Carlo.", ""]
    return "\n".join(L)
