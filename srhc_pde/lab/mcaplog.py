"""A flown run as MCAP (``srhc-pde log2mcap``): an ``srhc-robot --log`` CSV with the bundle it flew,
and optionally the ground station's ``station.jsonl``, on the channels of a simulated mission
(:mod:`srhc_pde.viz.scene`), so that a real run and its simulated fan open side by side.

Messages are stamped with the log's wall-clock time (``wall_s``), the clock the station's log
uses too. The robot's event rows and every station record go on ``/events``; a station plan's
leg outlines replace the legs on ``/legs`` when it was sent. Rows that cannot
be read (a line cut short when the robot was switched off, a field that is not a number) are
skipped and counted; a Stop the robot sent without a valid pose is a command without a pose.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.runlog import LOG_COLUMNS
from ..viz.mcapfile import mcap_file
from ..viz.scene import command_record, foxglove_sdk
from .readers import LogError, read_csv_rows

__all__ = ["log_to_mcap", "LogConversion"]


@dataclass(frozen=True)
class LogConversion:
    """What :func:`log_to_mcap` wrote: the file, the steps and events it took, and the rows and
    station lines it skipped."""

    path: Path
    steps: int
    events: int
    skipped_rows: int
    skipped_station_lines: int


def _pose(cells: dict):
    """``(x, y, θ)`` of a row, or None for a row without a pose (a Stop no valid pose asked for)."""
    x, y, th = (float(cells[k]) for k in ("x", "y", "theta"))
    if not all(math.isfinite(v) for v in (x, y, th)):
        if any(math.isfinite(v) for v in (x, y, th)):
            raise ValueError("part of a pose")
        return None
    return x, y, th


def _station_records(path: Path):
    """The station log's records, and how many lines could not be read."""
    if not path.is_file():
        raise LogError(f"{path}: station log not found")
    records, bad = [], 0
    with open(path, encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                rec = json.loads(line)
                t, kind = float(rec.pop("t")), str(rec.pop("kind"))
                if "outlines" in rec:
                    rec["outlines"] = _outlines(rec["outlines"])
                records.append((t, kind, rec))
            except (ValueError, KeyError, TypeError, AttributeError):
                bad += 1
    return records, bad


def _outlines(doc) -> dict:
    """A station plan's leg outlines, checked (ValueError, KeyError or TypeError if malformed)."""
    out = {}
    for leg_id, shape in doc.items():
        rings = [np.asarray(ring, float).reshape(-1, 2) for ring in shape["rings"]]
        gx, gy, r = (float(v) for v in shape["goal"])
        if not all(np.isfinite(ring).all() and len(ring) >= 3 for ring in rings) or not r > 0:
            raise ValueError(f"leg {leg_id}: not an outline")
        out[str(leg_id)] = {"rings": rings, "goal": [gx, gy, r]}
    return out


def log_to_mcap(log, bundle, out, station_log=None) -> LogConversion:
    """Write the run of ``log`` (flown with ``bundle``, a path or a loaded Bundle) to the MCAP
    file ``out``, its Foxglove layout beside it (``NAME.layout.json``; both written whole or not
    at all).

    Raises
    ------
    LogError
        ``log`` is missing or not an srhc-robot log, or holds no readable step; ``station_log`` is
        missing. (A leg index is kept as the robot logged it: with a station, legs beyond the
        bundle's are those of the plans it sent.)
    BundleError
        The bundle is missing or damaged.
    """
    from ..core.bundle import Bundle, load_bundle

    foxglove_sdk()
    log, out = Path(log), Path(out)
    rows = read_csv_rows(log)
    if not rows or tuple(rows[0][:len(LOG_COLUMNS)]) != LOG_COLUMNS:
        raise LogError(f"{log}: not an srhc-robot log (header {','.join(LOG_COLUMNS)})")
    b = bundle if isinstance(bundle, Bundle) else load_bundle(bundle)
    legs = list(b.legs)
    specs = {c.name: c for c in b.profile.commands}
    steps, events, skipped = [], [], 0
    for row in rows[1:]:
        cells = dict(zip(LOG_COLUMNS, row))
        try:
            wall = float(cells["wall_s"])
            if not math.isfinite(wall):
                raise ValueError(cells["wall_s"])
            if cells.get("command") == "event":
                events.append((wall, cells.get("reason", "")))
                continue
            name = cells["command"]
            spec = specs.get(name)
            rate, speed = (spec.rate, spec.speed) if spec is not None else (0.0, 0.0) if name == "Stop" else (None, None)
            step = (wall, _pose(cells), command_record(0, int(cells["leg"]), name, (cells["left"], cells["right"]),
                                                       _number(cells["omega"]), rate, speed, cells.get("reason", "")))
        except (KeyError, ValueError):
            skipped += 1
            continue
        steps.append(step)
    if not steps:
        raise LogError(f"{log}: no readable control step ({skipped} rows skipped)")
    station, bad_station = _station_records(Path(station_log)) if station_log is not None else ([], 0)

    with mcap_file(out, len(legs)) as ch:
        timeline = sorted([(t, 0, ("robot", "event", {"reason": reason})) for t, reason in events]
                          + [(t, 0, ("station", kind, rec)) for t, kind, rec in station]
                          + [(step[0], 1, step) for step in steps], key=lambda e: (e[0], e[1]))
        ns0 = _ns(timeline[0][0])
        ch.log_legs(legs, ns0)
        ch.log_fields(legs, ns0)
        for t, is_step, item in timeline:
            if is_step:
                ch.log_step(_ns(t), *(item[1] or (None, None, None)), item[2])
            else:
                source, kind, rec = item
                ch.log_event(_ns(t), source, kind, {k: v for k, v in rec.items() if k != "outlines"})
                if kind == "plan" and rec.get("outlines"):  # legs replaced in flight
                    ch.log_outlines(_ns(t), rec["outlines"], rec.get("generation"))
    return LogConversion(out, len(steps), len(events) + len(station), skipped, bad_station)


def _number(cell: str):
    """A cell's number, or None (an empty or unreadable ω*)."""
    try:
        return float(cell)
    except ValueError:
        return None


def _ns(wall_s: float) -> int:
    return int(round(wall_s * 1e9))
