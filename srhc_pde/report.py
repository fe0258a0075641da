"""The validation report (``srhc-pde validate``): PDE against Monte Carlo, convergence, cost.

Writes ``DIR/report.md``, the PNG figures it embeds and ``DIR/report.json`` with every number.
The Monte Carlo reference is the committed one (``validation/reference/mc_<domain>.json``,
20 000 paths per state; regenerate with ``validation/make_mc_reference.py``).

Sections: (1) PDE vs Monte Carlo at the reference states of each canonical domain; (2) grid
convergence, error against h and against nθ with fitted orders; (3) accuracy per cost, the PDE
at several resolutions against the original Monte Carlo field method at several path counts,
with the headline cost ratio on the same grid; (4) the paper's Figure 4; (5) the solver
benchmark table; (6) the controllers on the wall course (p*, quantized ω*, max-success) for the
default and the slow-turning profile. ``quick`` runs the same code on fewer cases (what CI runs).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .formats.domainfile import load_domain
from .core.errors import SrhcError
from .core.files import staged_files
from .core.model import DubinsModel
from .core.resources import reference_path

__all__ = ["build_report", "load_reference", "reference_errors", "DOMAINS"]

DOMAINS = ("straight", "left", "right")


def load_reference(name: str) -> dict:
    """The committed Monte Carlo reference of a canonical domain (shipped with the package), as arrays."""
    path = reference_path(name)
    if not path.is_file():
        raise SrhcError(f"{path}: Monte Carlo reference missing; run validation/make_mc_reference.py")
    ref = json.loads(path.read_text())
    ref.setdefault("near_goal", [False] * len(ref["p"]))
    for k in ("states", "p", "low", "high", "near_wall", "near_goal"):
        ref[k] = np.array(ref[k])
    ref["far"] = ~ref["near_wall"] & ~ref["near_goal"]  # >= 5 mm from walls, not a near-goal state
    from .montecarlo.statistics import wilson_interval

    ref["low99"], ref["high99"] = wilson_interval(np.round(ref["p"] * ref["n_paths"]), ref["n_paths"], 0.99)
    return ref


def reference_errors(field, ref) -> dict:
    """``field``'s errors against a Monte Carlo reference (:func:`load_reference`): RMS and max over
    the states far from walls, max near walls, RMS and max near the goal, the share inside the
    99 % intervals, and the field's values ``g``."""
    g = field.probability(ref["states"])
    e = g - ref["p"]
    far, near, goal = ref["far"], ref["near_wall"], ref["near_goal"]
    inside = (g >= ref["low99"]) & (g <= ref["high99"])
    nan = float("nan")
    return {"g": g, "rms_far": float(np.sqrt(np.mean(e[far] ** 2))), "max_far": float(np.abs(e[far]).max()),
            "max_near": float(np.abs(e[near]).max()) if near.any() else nan,
            "rms_near_goal": float(np.sqrt(np.mean(e[goal] ** 2))) if goal.any() else nan,
            "max_near_goal": float(np.abs(e[goal]).max()) if goal.any() else nan,
            "inside99": float(inside.mean()), "inside99_far": float(inside[far].mean())}


def _row(errors: dict, ref: dict) -> dict:
    """A report row: the errors of :func:`reference_errors` (without the values) and the reference's size."""
    return {k: v for k, v in errors.items() if k != "g"} | {"states": int(len(ref["p"])), "mc_paths": int(ref["n_paths"])}


def _fit_order(hs, errs) -> float:
    return float(np.polyfit(np.log(hs), np.log(errs), 1)[0])


def _scatter(results, refs, path):
    from .plots import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, len(results), figsize=(4.3 * len(results), 4.2), constrained_layout=True)
    for ax, name in zip(np.atleast_1d(axes), results):
        ref, g = refs[name], results[name]["g"]
        yerr = np.vstack([ref["p"] - ref["low99"], ref["high99"] - ref["p"]])
        for m, style, lab in ((ref["far"], "o", "≥ 5 mm from walls"), (ref["near_wall"], "s", "0.1–5 mm from a wall"),
                              (ref["near_goal"], "^", "2–15 mm from the goal, grazing it")):
            ax.errorbar(ref["p"][m], g[m], xerr=yerr[:, m], fmt=style, ms=3.5, lw=0.8, label=lab)
        ax.plot([0, 1], [0, 1], "k-", lw=0.7)
        ax.set_xlabel("Monte Carlo g (99 % interval)")
        ax.set_ylabel("PDE g")
        ax.set_title(f"{name}: RMS {results[name]['rms_far']:.4f}, max {results[name]['max_far']:.3f}")
        ax.legend(fontsize=7)
    save_figure(fig, path)


def _lines(path, series, xlabel, title, ylabel="RMS error in g vs Monte Carlo"):
    from .plots import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 4.2), constrained_layout=True)
    for label, xs, ys, style in series:
        ax.loglog(xs, ys, style, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def _controllers(quick: bool, workers: int, say, scheduler) -> dict:
    """The controller comparison (:func:`~srhc_pde.missions.comparison.compare_controllers`) on the wall
    course for the default and the slow-turning profile; ``quick`` at h = 2 mm, nθ = 32."""
    import dataclasses

    from .core.commands import load_profile
    from .missions.comparison import compare_controllers
    from .missions.mission import load_mission

    mission = load_mission("wall_course")
    if quick:
        mission = dataclasses.replace(mission, resolution=(2.0, 32))
    slow = load_profile("octoroach_slow")
    # quick: a 200 s horizon (2.4x the course at the slowest command's speed) keeps runs that circle
    # from holding the simulation for the default ten times that
    doc = compare_controllers(mission, [slow], runs=300 if quick else 2000, seed=7, workers=workers, progress=say,
                              scheduler=scheduler, t_max=200.0 if quick else None)
    h, nt = mission.resolution
    return doc | {"mission": mission.name, "resolution": {"h": h, "n_theta": nt}}


def build_report(out_dir, quick: bool = False, workers: int = 1, progress=None, scheduler=None,
                 benchmark=None, goal_patch=None) -> dict:
    """Compute and write the report; returns the JSON document. The report's files appear in
    ``out_dir`` together when it is done, or not at all; other files there are left alone.

    Parameters
    ----------
    out_dir : path
        Created if missing.
    quick : bool
        Fewer convergence and cost cases (minutes instead of tens of minutes).
    workers : int
        Processes for the Monte Carlo cost study.
    scheduler : str or distributed.Client, optional
        Run the Monte Carlo on a Dask cluster instead.
    benchmark : path, optional
        A ``bench_solve.json`` (``validation/bench_solve.py``) to show as section 5.
    goal_patch : GoalPatch, optional
        Also compare the default fields with this goal patch (:mod:`srhc_pde.core.patch`) against the
        reference (``pde_vs_mc_goal_patch``).
    """
    with staged_files(out_dir) as stage:
        return _build_report(stage, quick, workers, progress, scheduler, benchmark, goal_patch)


def _build_report(out: Path, quick, workers, progress, scheduler, benchmark, goal_patch) -> dict:
    """:func:`build_report`'s work, writing into ``out`` (the staged directory)."""
    from .core.grid import classify_nodes
    from .montecarlo.fieldestimate import estimate_field_cost, hit_probability_mc
    from .numerics.fieldsolve import (
        DEFAULT_H,
        DEFAULT_N_THETA,
        DEFAULT_SCHEME,
        add_goal_patch,
        goal_patch_grid,
        make_grid,
        solve_field,
    )
    from .plots import plot_field_slices

    say = progress or (lambda m: None)
    model = DubinsModel()
    t_start = time.perf_counter()
    doc: dict = {"quick": quick, "model": model.describe(), "default": {"h": DEFAULT_H, "n_theta": DEFAULT_N_THETA,
                                                                       "scheme": DEFAULT_SCHEME}}
    domains = {n: load_domain(n) for n in DOMAINS}
    refs = {n: load_reference(n) for n in DOMAINS}
    for d in domains.values() if goal_patch is not None else ():
        goal_patch_grid(d, make_grid(d), goal_patch)  # a bad patch fails before any work

    # 1. PDE vs Monte Carlo at the default resolution
    say("PDE vs Monte Carlo at the default resolution")
    fields, acc = {}, {}
    for n, d in domains.items():
        t0 = time.perf_counter()
        fields[n] = solve_field(d, model)
        acc[n] = reference_errors(fields[n], refs[n])
        acc[n]["solve_s"] = time.perf_counter() - t0
        acc[n]["unknowns"] = fields[n].stats["unknowns"]
    _scatter(acc, refs, out / "pde_vs_mc.png")
    doc["pde_vs_mc"] = {n: _row(a, refs[n]) for n, a in acc.items()}
    if goal_patch is not None:
        say(f"PDE with a goal patch (h = {goal_patch.h:g} mm) vs Monte Carlo")
        doc["goal_patch"] = goal_patch.describe()
        doc["pde_vs_mc_goal_patch"] = {}
        for n, d in domains.items():
            t0 = time.perf_counter()
            patched = add_goal_patch(fields[n], model, goal_patch)
            a = reference_errors(patched, refs[n])
            doc["pde_vs_mc_goal_patch"][n] = _row(a, refs[n]) | {
                "patch_s": time.perf_counter() - t0, "patch_unknowns": patched.patch.stats["unknowns"]}

    # 2. grid convergence (straight; all domains in the full report)
    say("grid convergence")
    conv_domains = ("straight",) if quick else DOMAINS
    hs = (4.0, 2.0) if quick else (4.0, 2.0, 1.0)
    nts = (16, 32) if quick else (16, 32, 64)
    conv = {}
    series_h, series_t = [], []
    for n in conv_domains:
        eh = [reference_errors(solve_field(domains[n], model, h=h, n_theta=DEFAULT_N_THETA if not quick else 32), refs[n])["rms_far"]
              for h in hs]
        h_fix = DEFAULT_H if not quick else 2.0
        et = [reference_errors(solve_field(domains[n], model, h=h_fix, n_theta=nt), refs[n])["rms_far"] for nt in nts]
        conv[n] = {"h": list(hs), "rms_vs_h": eh, "order_h": _fit_order(hs, eh),
                   "n_theta": list(nts), "rms_vs_n_theta": et, "order_dtheta": _fit_order(1 / np.array(nts), et),
                   "n_theta_for_h_study": DEFAULT_N_THETA if not quick else 32, "h_for_n_theta_study": h_fix}
        series_h.append((f"{n} (order {conv[n]['order_h']:.2f})", hs, eh, "-o"))
        series_t.append((f"{n} (order {conv[n]['order_dtheta']:.2f})", 2 * np.pi / np.array(nts), et, "-s"))
    _lines(out / "convergence_h.png", series_h, "h (mm)", "error against h")
    _lines(out / "convergence_theta.png", series_t, "Δθ (rad)", "error against Δθ")
    doc["convergence"] = conv

    # 3. accuracy per cost (straight)
    say("accuracy per cost: PDE resolutions against the Monte Carlo field method")
    name = "straight"
    ref = refs[name]
    far = ref["far"]
    levels = ((4.0, 16), (2.0, 32)) if quick else ((4.0, 16), (2.0, 32), (1.5, 48), (1.0, 64))
    pde_pts = []
    for h, nt in levels:
        t0 = time.perf_counter()
        f = solve_field(domains[name], model, h=h, n_theta=nt)
        wall = time.perf_counter() - t0
        pde_pts.append({"h": h, "n_theta": nt, "unknowns": f.stats["unknowns"], "wall_s": wall,
                        "rms_far": reference_errors(f, ref)["rms_far"]})
    grid = make_grid(domains[name], DEFAULT_H, DEFAULT_N_THETA)
    labels = classify_nodes(grid, domains[name])
    path_counts = (50, 500) if quick else (50, 100, 500, 2000)
    mc_pts = []
    for k, n_paths in enumerate(path_counts):
        # the Monte Carlo field's error at its own nodes: n_paths runs from each reference state
        r = hit_probability_mc(domains[name], model, ref["states"][far], n_paths, seed=1000 + k, workers=workers,
                               scheduler=scheduler)
        rms = float(np.sqrt(np.mean((r.p - ref["p"][far]) ** 2)))
        cost = estimate_field_cost(domains[name], model, grid, labels, n_paths, workers=workers,
                                   sample=40 if quick else 200, seed=2000 + k, scheduler=scheduler)
        mc_pts.append({"n_paths": n_paths, "rms_far": rms, **cost})
    same_grid_pde = next((p for p in pde_pts if p["h"] == DEFAULT_H and p["n_theta"] == DEFAULT_N_THETA), None)
    if same_grid_pde is None:
        f = fields[name]
        same_grid_pde = {"h": DEFAULT_H, "n_theta": DEFAULT_N_THETA, "unknowns": f.stats["unknowns"],
                         "wall_s": acc[name]["solve_s"], "rms_far": acc[name]["rms_far"]}
    mc500 = next(p for p in mc_pts if p["n_paths"] == 500)
    headline = {"grid": {"h": DEFAULT_H, "n_theta": DEFAULT_N_THETA, "nodes": mc500["nodes"]},
                "pde_wall_s": same_grid_pde["wall_s"], "pde_rms": same_grid_pde["rms_far"],
                "mc500_projected_s": mc500["projected_s"], "mc500_rms": mc500["rms_far"],
                "cost_ratio": mc500["projected_s"] / same_grid_pde["wall_s"],
                "pde_at_least_as_accurate": bool(same_grid_pde["rms_far"] <= mc500["rms_far"])}
    _lines(out / "accuracy_per_cost.png",
           [("PDE (aligned), h = " + ", ".join(f"{p['h']:g}" for p in pde_pts) + " mm",
             [p["wall_s"] for p in pde_pts], [p["rms_far"] for p in pde_pts], "-o"),
            ("Monte Carlo field, " + ", ".join(str(p["n_paths"]) for p in mc_pts) + " paths/node",
             [p["projected_s"] for p in mc_pts], [p["rms_far"] for p in mc_pts], "--s")],
           "wall time for the whole field on the same grid (s; Monte Carlo extrapolated)",
           "accuracy per cost, straight domain")
    doc["accuracy_per_cost"] = {"pde": pde_pts, "montecarlo": mc_pts, "headline": headline}

    # 4. Figure 4
    say("Figure 4")
    for n in DOMAINS:
        plot_field_slices(fields[n], out / f"figure4_{n}.png")

    # 5. solver benchmark table
    doc["benchmark"] = None
    if benchmark is not None:
        try:
            doc["benchmark"] = json.loads(Path(benchmark).read_text())
        except (OSError, ValueError) as exc:
            raise SrhcError(f"{benchmark}: not a readable benchmark JSON ({exc})") from None

    # 6. controllers on the wall course, default and slow-turning profiles
    say("controllers on the wall course: p*, quantized omega*, max-success")
    doc["controllers"] = _controllers(quick, workers, say, scheduler)
    doc["wall_s"] = time.perf_counter() - t_start
    (out / "report.json").write_text(json.dumps(doc, indent=1, default=float))
    (out / "report.md").write_text(_markdown(doc))
    return doc


def _markdown(doc: dict) -> str:
    d = doc["default"]
    L = [f"# srhc_pde validation report{' (quick)' if doc['quick'] else ''}", "",
         f"Model v = {doc['model']['v']:g} mm/s, sigma = {doc['model']['sigma']}; default scheme `{d['scheme']}` at "
         f"h = {d['h']:g} mm, n_theta = {d['n_theta']}. Generated in {doc['wall_s']:.0f} s.", "",
         "## 1. PDE against Monte Carlo", "",
         "Reference: the committed Monte Carlo estimates (20 000 paths per state). Errors over the states "
         ">= 5 mm from walls ('far'), 0.1-5 mm from a wall ('near wall') and 2-15 mm from the goal disc's edge "
         "heading within 30 degrees of grazing it ('near goal'); 'inside 99 %' is the fraction of states "
         "where the PDE value lies inside the Monte Carlo 99 % Wilson interval.", "",
         "| domain | states | unknowns | solve (s) | RMS far | max far | max near wall | RMS near goal | max near goal "
         "| inside 99 % (far) | inside 99 % (all) |",
         "|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = [(n, a["unknowns"], a["solve_s"], a) for n, a in doc["pde_vs_mc"].items()]
    if "goal_patch" in doc:
        rows += [(f"{n} + goal patch", a["patch_unknowns"], a["patch_s"], a) for n, a in doc["pde_vs_mc_goal_patch"].items()]
    for n, unknowns, secs, a in rows:
        L.append(f"| {n} | {a['states']} | {unknowns:,} | {secs:.1f} | {a['rms_far']:.4f} | "
                 f"{a['max_far']:.4f} | {a['max_near']:.4f} | {a['rms_near_goal']:.4f} | {a['max_near_goal']:.4f} | "
                 f"{a['inside99_far']:.0%} | {a['inside99']:.0%} |")
    if "goal_patch" in doc:
        gp = doc["goal_patch"]
        L += ["", f"'+ goal patch': the same fields with a goal patch (h = {gp['h']:g} mm within {gp['margin']:g} mm "
              "of the goal's edge; its unknowns and its own solve time), read from it where it covers the state."]
    L += ["", "![PDE vs Monte Carlo](pde_vs_mc.png)", "", "## 2. Grid convergence", "",
          "| domain | h (mm) | RMS | fitted order in h | n_theta | RMS | fitted order in dtheta |", "|---|---|---|---|---|---|---|"]
    for n, c in doc["convergence"].items():
        L.append(f"| {n} | {', '.join(f'{h:g}' for h in c['h'])} | {', '.join(f'{e:.4f}' for e in c['rms_vs_h'])} | "
                 f"{c['order_h']:.2f} | {', '.join(map(str, c['n_theta']))} | "
                 f"{', '.join(f'{e:.4f}' for e in c['rms_vs_n_theta'])} | {c['order_dtheta']:.2f} |")
    L += ["", "The h study holds n_theta fixed and the n_theta study holds h fixed (see report.json); an order near 0 "
          "means the other parameter (or the reference's noise, about 0.003) dominates.", "",
          "![error against h](convergence_h.png) ![error against dtheta](convergence_theta.png)", "",
          "## 3. Accuracy per cost (straight domain)", ""]
    a = doc["accuracy_per_cost"]
    hl = a["headline"]
    L += [f"**Headline:** on the same grid (h = {hl['grid']['h']:g} mm, n_theta = {hl['grid']['n_theta']}, "
          f"{hl['grid']['nodes']:,} nodes) the original method with 500 paths per node would take "
          f"{hl['mc500_projected_s']:,.0f} s (extrapolated from a measured subset of nodes) against "
          f"{hl['pde_wall_s']:.1f} s for the PDE: **{hl['cost_ratio']:,.0f}x** the cost, with RMS error "
          f"{hl['mc500_rms']:.4f} against the PDE's {hl['pde_rms']:.4f} "
          f"({'the PDE is at least as accurate' if hl['pde_at_least_as_accurate'] else 'the PDE is LESS accurate'}).", "",
          "| method | resolution | wall time (s) | RMS far |", "|---|---|---|---|"]
    for p in a["pde"]:
        L.append(f"| PDE | h = {p['h']:g} mm, n_theta = {p['n_theta']} ({p['unknowns']:,} unknowns) | "
                 f"{p['wall_s']:.2f} | {p['rms_far']:.4f} |")
    for p in a["montecarlo"]:
        L.append(f"| Monte Carlo field | {p['n_paths']} paths/node on {p['nodes']:,} nodes | "
                 f"{p['projected_s']:,.0f} (extrapolated from {p['sample']} nodes) | {p['rms_far']:.4f} |")
    L += ["", "The Monte Carlo field's error is measured at the reference states themselves (as if they were grid "
          "nodes), so it leaves out the interpolation error a gridded Monte Carlo field would add.", "",
          "![accuracy per cost](accuracy_per_cost.png)", "", "## 4. The paper's Figure 4", "",
          "g (top) and omega* (bottom) on (x, y) slices at headings 0, 90 and -90 degrees.", ""]
    L += [f"![Figure 4, {n}](figure4_{n}.png)" for n in DOMAINS]
    L += ["", "## 5. Solver benchmark", ""]
    b = doc.get("benchmark")
    if b:
        L += [f"From `validation/results/bench_solve.json` (commit {b['commit'][:12]}, {b['machine']}).", "",
              "| domain | scheme | h | n_theta | unknowns | total (s) | iterations | RMS err | max err |",
              "|---|---|---|---|---|---|---|---|---|"]
        for r in b["rows"]:
            L.append(f"| {r['domain']} | {r['scheme']} | {r['h']:g} | {r['n_theta']} | {r['unknowns']:,} | "
                     f"{r['total_s']:.2f} | {r['iterations']} | {r.get('rms_far', float('nan')):.4f} | "
                     f"{r.get('max_far', float('nan')):.4f} |")
    else:
        L.append("No solver benchmark given (`srhc-pde validate --benchmark validation/results/bench_solve.json`, "
                 "written by `make bench`).")
    c = doc.get("controllers")
    if c:
        from .missions.comparison import comparison_markdown

        res = c["resolution"]
        where = ("the default resolution" if res["h"] is None else f"h = {res['h']:g} mm, n_theta = {res['n_theta']}")
        L += ["", f"## 6. Controllers on the {c['mission']} mission", "",
              f"At {where}: the best success probability the robot's commands allow (p*), against the quantized "
              "omega* controller and the max-success controller, for the default profile and the slow-turning one.",
              "", comparison_markdown(c, heading="###")]
    return "\n".join(L) + "\n"
