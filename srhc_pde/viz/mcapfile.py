"""MCAP files for Foxglove: a planned or canonical mission with its simulated runs played back.

The scene (arena, plan, legs, fields, the fan of runs) is logged at the file's start time; the
recorded Monte Carlo runs follow one after another on the robot's channels (pose, trail,
command, outcome), each starting :data:`RUN_GAP_S` after the previous one ended. Channels and
schemas: :mod:`srhc_pde.viz.scene`. Beside every file ``NAME.mcap`` goes ``NAME.layout.json``,
a Foxglove layout that shows it (:func:`~srhc_pde.viz.scene.layout_json`; import it in Foxglove
with the file open). Both are written beside their destination and renamed into place when
complete.
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

import numpy as np

from .scene import SceneChannels, command_record, foxglove_sdk, layout_json

__all__ = ["write_scene_mcap", "run_commands", "mcap_file", "RUN_GAP_S"]

RUN_GAP_S = 1.0


def write_scene_mcap(path, legs, profile, runs=(), success=(), *, arena_free=None, arena_source: str = "",
                     path_mm=None, waypoints_mm=None, start_ns: int | None = None) -> Path:
    """Write the scene and the recorded runs to the MCAP file ``path``.

    Parameters
    ----------
    path : path
        The file to write (replaced if it exists; written whole or not at all).
    legs : list of Leg
        The mission's legs (fields placed in the world).
    profile : RobotProfile
        Names and gains of the commands the runs used.
    runs : list of dict
        Recorded runs (``MissionRuns.trajectories``: arrays ``t``, ``x``, ``y``, ``theta``, ``leg``,
        ``command``), NaN after a run ended.
    success : sequence of bool
        Whether each run succeeded, the recorded ones first (extra entries are ignored).
    arena_free : shapely geometry, optional
        The arena's free space (a planned mission); its boundary rings go on ``/arena``.
    path_mm, waypoints_mm : (n, 2) arrays, optional
        The reference path and the waypoints (a planned mission).
    start_ns : int, optional
        The file's start time (ns since the epoch; default now).
    """
    ns0 = time.time_ns() if start_ns is None else int(start_ns)
    with mcap_file(path, len(legs)) as ch:
        if arena_free is not None:
            ch.log_arena(arena_free, ns0, arena_source)
        if path_mm is not None:
            ch.log_plan(path_mm, waypoints_mm if waypoints_mm is not None else np.zeros((0, 2)), ns0)
        ch.log_legs(legs, ns0)
        ch.log_fields(legs, ns0)
        ch.log_runs(runs, success, ns0)
        t = 0.0
        for r, (run, ok) in enumerate(zip(runs, success)):
            t = _play(ch, legs, profile, r, run, bool(ok), ns0, t) + RUN_GAP_S
    return Path(path)


@contextlib.contextmanager
def mcap_file(path, n_legs: int):
    """The :class:`SceneChannels` of a new MCAP file ``path`` (and its layout for ``n_legs`` legs,
    ``NAME.layout.json``): both appear when the block ends, replacing older ones, or, on an
    error, neither does."""
    fg = foxglove_sdk()
    path = Path(path)
    layout = path.with_name(path.stem + ".layout.json")
    tmp, tmp_layout = (p.with_name(f".{p.name}.partial") for p in (path, layout))
    tmp.unlink(missing_ok=True)
    ctx = fg.Context()
    writer = fg.open_mcap(tmp, context=ctx)
    try:
        yield SceneChannels(ctx)
        writer.close()
        tmp_layout.write_text(layout_json(n_legs))
    except BaseException:
        writer.close()
        tmp.unlink(missing_ok=True)
        tmp_layout.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)
    os.replace(tmp_layout, layout)


def run_commands(legs, profile, run: dict, index: int = 0) -> list[dict]:
    """The ``srhc_pde.Command`` records of a recorded run's live steps (ω* from the leg's field at
    the pose; None where it is undefined)."""
    return _records(legs, profile, run, _live(run), index)


def _live(run: dict) -> np.ndarray:
    """The samples of a recorded run at which it was still going (a pose and a command)."""
    return np.flatnonzero(np.isfinite(run["x"]) & (np.asarray(run["command"]) >= 0))


def _records(legs, profile, run: dict, live: np.ndarray, index: int) -> list[dict]:
    world = np.column_stack([run["x"][live], run["y"][live], run["theta"][live]])
    leg = np.asarray(run["leg"])[live].astype(int)
    omega = np.full(len(live), np.nan)
    for li in np.unique(leg):
        m = leg == li
        omega[m] = legs[li].field.omega(legs[li].pose.to_local(world[m]))
    out = []
    for j, i in enumerate(live):
        c = profile.commands[int(run["command"][i])]
        out.append(command_record(index, leg[j], c.name, c.gains, omega[j], c.rate, c.speed))
    return out


def _play(ch: SceneChannels, legs, profile, r: int, run: dict, ok: bool, ns0: int, t0: float) -> float:
    """Log run ``r`` from time ``t0`` (s after ``ns0``); returns the time it ended."""
    live = _live(run)
    t_end = t0
    for i, cmd in zip(live, _records(legs, profile, run, live, r)):
        t_end = t0 + float(run["t"][i])
        ch.log_step(ns0 + int(round(t_end * 1e9)), float(run["x"][i]), float(run["y"][i]), float(run["theta"][i]), cmd)
    legs_done = len(legs) if ok else int(np.asarray(run["leg"])[live[-1]]) if len(live) else 0
    ch.log_outcome(ns0 + int(round(t_end * 1e9)), r, ok, t_end - t0, legs_done)
    return t_end
