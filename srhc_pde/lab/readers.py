"""Lab data for ``srhc-pde identify``: ROS bags, motion-capture CSV exports, the runtime's own log.

:func:`read_lab_logs` takes each file in the format it finds:

- **ROS bags** (the optional ``ros`` extra, the pure-Python ``rosbags``; no ROS install): ROS 1
  ``.bag``, ROS 2 bag folders (``.db3`` or ``.mcap`` storage) and bare ``.mcap`` files. The pose
  topic (``topic``) is a ``geometry_msgs/PoseStamped``, ``geometry_msgs/TransformStamped``,
  ``tf2_msgs/TFMessage`` (the transform whose ``child_frame_id`` is ``child_frame``) or
  ``nav_msgs/Odometry``; time from the header stamp, metres → mm, heading the yaw of the
  quaternion (ROS: z up). Labels from a ``std_msgs/String`` topic (``command_topic``: the last
  command received at or before each pose, both by the bag's receive times).
- **OptiTrack Motive CSV** (first line ``Format Version,…``): the rigid body named ``body``; the
  length unit and rotation type (quaternion or an Euler order, degrees) from the header; Motive's
  up axis is y (ground plane x–z, the planar frame is (x, −z)) unless the header says otherwise
  (an ``Up Axis`` entry) or ``up_axis`` is given; blank cells (occluded frames) split the run.
- **Vicon CSV** (Nexus or Tracker, first line a section name such as ``Segments``, ``Objects`` or
  ``Trajectories``, then the frame rate, subject names, column names and units): a ``Segments`` or
  ``Objects`` pose of ``body`` (``RX, RY, RZ`` helical angles and ``TX, TY, TZ``), or two
  ``Trajectories`` markers of ``body`` (``markers = (front, back)``: position their midpoint,
  heading back → front); units from the units row; z up; time = frame number / frame rate.
- **The runtime's log** (``srhc-robot --log``, header ``wall_s,t,x,y,theta,leg,…``): the commands
  the controller actually sent are the labels.
- anything else is the package's own CSV (:func:`read_logs`): a header naming at least the
  columns ``run,t,x,y,theta,command`` (run id, s, mm, mm, rad, command label); ``units="m"``
  reads x, y in metres, ``angles="deg"`` reads θ in degrees. Several runs share a file through
  the run column; several files are concatenated (run ids are prefixed by the file).

For the formats without a command column, labels come from ``commands`` (a CSV of
``t_start,t_end,command`` intervals on the poses' clock) or ``label`` (one command for the whole
file). Samples are split into runs at label changes, at intervals longer than ``gap_s`` and at
missing or non-finite samples; a label governs from its sample to the next one, so a run ends on
the first sample of the next label. Runs labelled ``Stop`` (the robot standing still) or not
labelled are left out, as are runs of fewer than two samples.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.commands import STOP
from ..core.errors import SrhcError, brief, one_line
from ..core.geometry import planar_pose
from ..core.runlog import LOG_COLUMNS

__all__ = ["LogError", "Run", "read_logs", "read_lab_logs", "read_bag", "read_motive_csv", "read_vicon_csv", "read_runtime_log", "runs_from_samples", "read_csv_rows",
           "RUNTIME_INTERVAL_S"]

REQUIRED = ("run", "t", "x", "y", "theta", "command")


class LogError(SrhcError):
    """A log file that cannot be used (the message names the file, row and column)."""


@dataclass
class Run:
    """One run: a label and its samples (s, mm, mm, rad)."""

    run_id: str
    label: str
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray


def read_logs(paths, units: str = "mm", angles: str = "rad", min_samples: int = 5) -> list[Run]:
    """Read one or more CSV logs into runs (see the module docstring).

    Raises
    ------
    LogError
        Missing columns, non-numeric cells, time not increasing within a run, a run with fewer
        than ``min_samples`` samples, or a run with several labels; naming file, row and column.
    """
    if units not in ("mm", "m"):
        raise LogError(f"units must be 'mm' or 'm', got {units!r}")
    if angles not in ("rad", "deg"):
        raise LogError(f"angles must be 'rad' or 'deg', got {angles!r}")
    scale = 1000.0 if units == "m" else 1.0
    ang = math.pi / 180 if angles == "deg" else 1.0
    runs: dict[str, dict] = {}
    for path in [Path(p) for p in paths]:
        if not path.is_file():
            raise LogError(f"{path}: log file not found")
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            header = [h.strip() for h in (reader.fieldnames or [])]
            missing = [c for c in REQUIRED if c not in header]
            if missing:
                raise LogError(f"{path}: missing column(s) {', '.join(missing)}; the header must have "
                               f"{','.join(REQUIRED)} (found {brief(','.join(header)) or 'nothing'})")
            reader.fieldnames = header
            for rowno, row in enumerate(reader, start=2):
                if None in row or any(row.get(c) is None for c in REQUIRED):
                    n = sum(v is not None for k, v in row.items() if k is not None) + len(row.get(None) or [])
                    raise LogError(f"{path}: row {rowno} has {n} cells; the header has {len(header)} "
                                   f"({brief(','.join(header))})")
                key = f"{path.name}:{row['run'].strip()}"
                vals = {}
                for col in ("t", "x", "y", "theta"):
                    cell = (row.get(col) or "").strip()
                    try:
                        v = float(cell)
                    except ValueError:
                        raise LogError(f"{path}: row {rowno}, column {col!r}: {cell!r} is not a number") from None
                    if not math.isfinite(v):
                        raise LogError(f"{path}: row {rowno}, column {col!r}: {cell!r} is not finite")
                    vals[col] = v
                label = (row.get("command") or "").strip()
                r = runs.setdefault(key, {"label": label, "rows": [], "first_row": rowno, "path": path})
                if label != r["label"]:
                    raise LogError(f"{path}: row {rowno}: run {row['run']!r} changes command from {r['label']!r} "
                                   f"to {label!r}; one run must hold one command")
                if r["rows"] and vals["t"] <= r["rows"][-1][0]:
                    raise LogError(f"{path}: row {rowno}, column 't': time {vals['t']:g} s does not increase in run "
                                   f"{row['run']!r} (previous {r['rows'][-1][0]:g} s)")
                r["rows"].append((vals["t"], vals["x"] * scale, vals["y"] * scale, vals["theta"] * ang))
    out = []
    for key, r in runs.items():
        if len(r["rows"]) < min_samples:
            raise LogError(f"{r['path']}: run {key.split(':', 1)[1]!r} (from row {r['first_row']}) has "
                           f"{len(r['rows'])} samples; at least {min_samples} are needed")
        a = np.array(r["rows"])
        out.append(Run(key, r["label"], a[:, 0], a[:, 1], a[:, 2], np.unwrap(a[:, 3])))
    if not out:
        raise LogError("the logs hold no samples")
    return out


BAG_SUFFIXES = (".bag", ".mcap", ".db3")
#: The asset types a Motive export's Type row names.
MOTIVE_TYPES = ("Rigid Body", "Rigid Body Marker", "Marker", "Bone", "Bone Marker")
VICON_SECTIONS = ("Trajectories", "Segments", "Objects", "Model Outputs", "Joints", "Devices")
LENGTH_MM = {"meters": 1000.0, "metres": 1000.0, "m": 1000.0, "centimeters": 10.0, "cm": 10.0,
             "millimeters": 1.0, "mm": 1.0}
#: Longest interval of the runtime's log that one command governs: its default run time on the robot.
RUNTIME_INTERVAL_S = 0.5


def _quaternions(values: np.ndarray, convert) -> np.ndarray:
    """Unit quaternions (x, y, z, w) from rows of rotation values by ``convert(Rotation, rows)`` (scipy);
    rows with a missing value stay NaN."""
    from scipy.spatial.transform import Rotation

    quat = np.full((len(values), 4), np.nan)
    good = np.isfinite(values).all(axis=1)
    if good.any():
        quat[good] = convert(Rotation, values[good]).as_quat()
    return quat


def runs_from_samples(source: str, t, x, y, theta, labels, gap_s: float, drop=(STOP, "")) -> list[Run]:
    """Runs of constant label from labelled samples (see the module docstring); ``labels[i]`` is the
    command in effect from sample ``i`` on."""
    t, x, y, theta = (np.asarray(a, float) for a in (t, x, y, theta))
    labels = list(labels)
    ok = np.isfinite(t) & np.isfinite(x) & np.isfinite(y) & np.isfinite(theta)
    runs, start = [], 0
    n = len(t)
    while start < n:
        if not ok[start]:
            start += 1
            continue
        end = start
        while (end + 1 < n and ok[end + 1] and labels[end + 1] == labels[start]
               and 0 < t[end + 1] - t[end] <= gap_s):
            end += 1
        stop = end + 1
        if end + 1 < n and ok[end + 1] and labels[end + 1] != "" and 0 < t[end + 1] - t[end] <= gap_s:
            stop = end + 2  # the label governed up to the first sample of the next one
        if labels[start] not in drop and stop - start >= 2:
            sl = slice(start, stop)
            runs.append(Run(f"{source}:{len(runs)}", labels[start], t[sl], x[sl], y[sl], np.unwrap(theta[sl])))
        start = end + 1
    return runs


def _interval_labels(t: np.ndarray, commands, label, where: str) -> list[str]:
    """Labels of samples at times ``t`` from an intervals CSV or one label."""
    if commands is None:
        if label is None:
            raise LogError(f"{where}: this format has no command labels; give --commands FILE "
                           "(t_start,t_end,command) or --label NAME")
        return [label] * len(t)
    path = Path(commands)
    if not path.is_file():
        raise LogError(f"{path}: command intervals file not found")
    out = [""] * len(t)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or [c.strip() for c in rows[0][:3]] != ["t_start", "t_end", "command"]:
        raise LogError(f"{path}: the header must be t_start,t_end,command")
    for rowno, row in enumerate(rows[1:], start=2):
        if not row:
            continue
        try:
            a, b, name = float(row[0]), float(row[1]), row[2].strip()
        except (IndexError, ValueError):
            raise LogError(f"{path}: row {rowno}: expected t_start,t_end,command, got {brief(','.join(row))!r}") from None
        if not (math.isfinite(a) and math.isfinite(b) and a < b):
            raise LogError(f"{path}: row {rowno}: interval [{row[0]}, {row[1]}] is not increasing")
        for i in np.flatnonzero((t >= a) & (t < b)):
            out[i] = name
    return out


def _latched(t: np.ndarray, times: list[float], values: list[str]) -> list[str]:
    """The last value at or before each of ``t`` ("" before the first)."""
    order = np.argsort(times, kind="stable")
    times, values = np.asarray(times, float)[order], [values[i] for i in order]
    idx = np.searchsorted(times, t, side="right") - 1
    return [values[i] if i >= 0 else "" for i in idx]


# -- ROS bags ------------------------------------------------------------------------------------
def _bag_pose(msg, msgtype: str):
    """``(stamp_s, (x, y, z), (qx, qy, qz, qw), child)`` of a pose message, or None."""
    if msgtype == "geometry_msgs/msg/PoseStamped":
        p, q, h, child = msg.pose.position, msg.pose.orientation, msg.header, None
    elif msgtype == "nav_msgs/msg/Odometry":
        p, q, h, child = msg.pose.pose.position, msg.pose.pose.orientation, msg.header, msg.child_frame_id
    elif msgtype == "geometry_msgs/msg/TransformStamped":
        p, q, h, child = msg.transform.translation, msg.transform.rotation, msg.header, msg.child_frame_id
    else:
        raise AssertionError(msgtype)
    return h.stamp.sec + 1e-9 * h.stamp.nanosec, (p.x, p.y, p.z), (q.x, q.y, q.z, q.w), child


POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/TransformStamped", "tf2_msgs/msg/TFMessage",
              "nav_msgs/msg/Odometry")


def read_bag(path, topic: str, command_topic=None, commands=None, label=None, child_frame=None,
             gap_s: float = 1.0) -> list[Run]:
    """Runs from a ROS 1 or ROS 2 bag (see the module docstring)."""
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise LogError(f"{path}: reading ROS bags needs rosbags: install 'srhc-pde[ros]'") from None
    path = Path(path)
    if path.suffix == ".db3" and path.is_file():
        path = path.parent  # a ROS 2 sqlite bag is its folder
    if not path.exists():
        raise LogError(f"{path}: bag not found")
    if not topic:
        raise LogError(f"{path}: give the pose topic with --topic")
    try:
        with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = {c.topic: c for c in reader.connections}
            held = brief(", ".join(f"{c.topic} ({c.msgtype})" for c in reader.connections), 300) or "no topics"
            if topic not in conns:
                raise LogError(f"{path}: no topic {topic!r}; the bag holds {held}")
            if conns[topic].msgtype not in POSE_TYPES:
                raise LogError(f"{path}: topic {topic!r} is {conns[topic].msgtype}; a pose topic is one of "
                               f"{', '.join(POSE_TYPES)}")
            if command_topic is not None:
                if command_topic not in conns:
                    raise LogError(f"{path}: no command topic {command_topic!r}; the bag holds {held}")
                if conns[command_topic].msgtype != "std_msgs/msg/String":
                    raise LogError(f"{path}: command topic {command_topic!r} is {conns[command_topic].msgtype}, "
                                   "not std_msgs/String")
            poses, children, cmd_times, cmd_values = [], set(), [], []
            wanted = [conns[topic]] + ([conns[command_topic]] if command_topic else [])
            for conn, stamp_ns, raw in reader.messages(connections=wanted):
                msg = reader.deserialize(raw, conn.msgtype)
                if conn.topic == command_topic:
                    cmd_times.append(stamp_ns * 1e-9)
                    cmd_values.append(str(msg.data).strip())
                    continue
                items = ([(tf, "geometry_msgs/msg/TransformStamped") for tf in msg.transforms]
                         if conn.msgtype == "tf2_msgs/msg/TFMessage" else [(msg, conn.msgtype)])
                for m, mt in items:
                    t, p, q, child = _bag_pose(m, mt)
                    children.add(child)
                    if conn.msgtype == "tf2_msgs/msg/TFMessage" and child != child_frame:
                        continue
                    poses.append((t if t > 0 else stamp_ns * 1e-9, stamp_ns * 1e-9, *p, *q))
    except LogError:
        raise
    except Exception as exc:  # rosbags raises its own types for damaged bags
        raise LogError(f"{path}: cannot read the bag ({type(exc).__name__}: {one_line(exc)})") from None
    if conns[topic].msgtype == "tf2_msgs/msg/TFMessage" and not poses:
        raise LogError(f"{path}: no transform of child frame {child_frame!r} on {topic}; give --child-frame, one of "
                       f"{brief(', '.join(sorted(str(c) for c in children)))}")
    if not poses:
        raise LogError(f"{path}: topic {topic!r} holds no messages")
    a = np.array(sorted(poses))
    t, received = a[:, 0], a[:, 1]
    with np.errstate(over="ignore"):  # absurd positions become inf, which runs_from_samples rejects
        xy, theta = planar_pose(a[:, 2:5] * 1000.0, a[:, 5:9])
    if command_topic is not None:
        labels = _latched(received, cmd_times, cmd_values)
    else:
        labels = _interval_labels(t, commands, label, str(path))
    return runs_from_samples(path.name, t, xy[:, 0], xy[:, 1], theta, labels, gap_s)


# -- motion-capture CSV exports -------------------------------------------------------------------
def read_csv_rows(path: Path) -> list[list[str]]:
    """The rows of a CSV file, cells stripped; LogError naming the file if it is missing or unreadable."""
    if not path.is_file():
        raise LogError(f"{path}: log file not found")
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            return [[c.strip() for c in row] for row in csv.reader(fh)]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise LogError(f"{path}: not a readable CSV file ({exc})") from None


def _float(cell: str) -> float:
    try:
        return float(cell) if cell else math.nan
    except ValueError:
        return math.nan


def read_motive_csv(path, body: str, commands=None, label=None, up_axis=None, gap_s: float = 1.0) -> list[Run]:
    """Runs of the rigid body ``body`` from an OptiTrack Motive CSV export (see the module docstring)."""
    path = Path(path)
    rows = read_csv_rows(path)
    meta = {rows[0][i]: rows[0][i + 1] for i in range(0, len(rows[0]) - 1, 2)} if rows else {}
    if "Format Version" not in meta:
        raise LogError(f"{path}: not a Motive CSV export (no 'Format Version' in the first line)")
    unit = meta.get("Length Units", "").lower()
    if unit not in LENGTH_MM:
        raise LogError(f"{path}: 'Length Units' is {brief(meta.get('Length Units'))!r}; expected Meters, Centimeters or "
                       "Millimeters")
    rot_type = meta.get("Rotation Type", "")
    if rot_type != "Quaternion" and sorted(rot_type) != ["X", "Y", "Z"]:
        raise LogError(f"{path}: 'Rotation Type' is {brief(rot_type)!r}; expected Quaternion or an Euler order like XYZ")
    up = (up_axis or meta.get("Up Axis") or "Y").lower()
    if up not in ("x", "y", "z"):
        raise LogError(f"{path}: the up axis must be x, y or z, got {brief(up)!r}")
    head = next((i for i, r in enumerate(rows) if r and r[0] == "Frame"), None)
    find = {r[1]: r for r in rows[1:head] if len(r) > 1 and r[1] in ("Type", "Name")}
    if ("Type" not in find or "Name" not in find) and head is not None:
        # Motive 1.21 and older: the rows carry no Type/Name labels; the Type row is the first one
        # naming asset types, the Name row the next
        typed = [i for i in range(1, head) if any(c in MOTIVE_TYPES for c in rows[i])]
        if typed and typed[0] + 1 < head:
            find = {"Type": rows[typed[0]], "Name": rows[typed[0] + 1]}
    if "Type" not in find or "Name" not in find or head is None or head < 1:
        raise LogError(f"{path}: the Motive header rows Type, Name and 'Frame,Time (Seconds),…' were not found")
    types, names, kinds, axes = find["Type"], find["Name"], rows[head - 1], rows[head]
    bodies = sorted({n for ty, n in zip(types, names) if ty == "Rigid Body" and n})
    if body not in bodies:
        raise LogError(f"{path}: no rigid body {body!r}; the export holds {brief(', '.join(bodies)) or 'none'} "
                       "(choose one with --body)")
    col = {}
    for j, (ty, n) in enumerate(zip(types, names)):
        if ty == "Rigid Body" and n == body and j < len(kinds) and j < len(axes):
            col.setdefault((kinds[j], axes[j]), j)
    rot_axes = ("X", "Y", "Z", "W") if rot_type == "Quaternion" else tuple(rot_type)
    need = [("Rotation", a) for a in rot_axes] + [("Position", a) for a in "XYZ"]
    missing = [f"{k} {a}" for k, a in need if (k, a) not in col]
    if missing:
        raise LogError(f"{path}: rigid body {body!r} has no column {', '.join(missing)}")
    data = [r for r in rows[head + 1:] if r and r[0]]
    t = np.array([_float(r[1]) if len(r) > 1 else math.nan for r in data])
    cell = lambda key: np.array([_float(r[col[key]]) if col[key] < len(r) else math.nan for r in data])  # noqa: E731
    with np.errstate(over="ignore"):  # absurd positions become inf, which runs_from_samples rejects
        pos = np.column_stack([cell(("Position", a)) for a in "XYZ"]) * LENGTH_MM[unit]
    rot = np.column_stack([cell(("Rotation", a)) for a in rot_axes])
    quat = rot if rot_type == "Quaternion" else _quaternions(rot, lambda R, v: R.from_euler(rot_type, v, degrees=True))
    xy, theta = planar_pose(pos, quat, up)
    labels = _interval_labels(t, commands, label, str(path))
    return runs_from_samples(path.name, t, xy[:, 0], xy[:, 1], theta, labels, gap_s)


def _vicon_sections(rows):
    """``name → (rate, subjects row, columns row, units row, data rows)`` of a Vicon CSV export."""
    out, i = {}, 0
    while i < len(rows):
        if rows[i] and rows[i][0] in VICON_SECTIONS and i + 4 < len(rows):
            name, rate = rows[i][0], _float(rows[i + 1][0] if rows[i + 1] else "")
            j = i + 5
            while j < len(rows) and rows[j] and any(rows[j]):
                j += 1
            out[name] = (rate, rows[i + 2], rows[i + 3], rows[i + 4], rows[i + 5:j])
            i = j
        else:
            i += 1
    return out


def _vicon_subject(owner: str) -> str:
    """The subject a Vicon column belongs to: ``octoroach:octoroach`` (Nexus) and ``Global Angle
    QBii:QBii`` (Tracker's object names) are ``octoroach`` and ``QBii``."""
    return owner.removeprefix("Global Angle ").split(":")[0]


def read_vicon_csv(path, body: str, markers=None, commands=None, label=None, gap_s: float = 1.0) -> list[Run]:
    """Runs of ``body`` from a Vicon Nexus or Tracker CSV export (see the module docstring)."""
    path = Path(path)
    sections = _vicon_sections(read_csv_rows(path))
    if not sections:
        raise LogError(f"{path}: not a Vicon CSV export (no section among {', '.join(VICON_SECTIONS)})")

    def columns(section):
        rate, subjects, cols, units, data = sections[section]
        owner, cur = [], ""
        for j in range(len(cols)):
            cur = subjects[j] if j < len(subjects) and subjects[j] else cur
            owner.append(cur)
        return rate, owner, cols, units, data

    def values(data, j, units, what):
        unit = units[j] if j < len(units) else ""
        scale = {"mm": 1.0, "m": 1000.0, "deg": math.pi / 180, "rad": 1.0}.get(unit)
        if scale is None:
            raise LogError(f"{path}: {brief(what)} is in {brief(unit)!r}; expected mm, m, deg or rad")
        with np.errstate(over="ignore"):  # as for the bags
            return np.array([_float(r[j]) if j < len(r) else math.nan for r in data]) * scale

    pose_section = next((s for s in ("Segments", "Objects") if s in sections), None)
    if markers is None and pose_section is not None:
        rate, owner, cols, units, data = columns(pose_section)
        mine = [j for j, o in enumerate(owner) if body in (_vicon_subject(o), o.split(":")[0], o)]
        if not mine:
            raise LogError(f"{path}: no subject {body!r} in {pose_section}; the export holds "
                           f"{brief(', '.join(sorted(set(o for o in owner if o)))) or 'none'} (choose one with --body)")
        idx = {cols[j]: j for j in mine}
        missing = [c for c in ("RX", "RY", "RZ", "TX", "TY", "TZ") if c not in idx]
        if missing:
            raise LogError(f"{path}: {pose_section} of {body!r} has no column {', '.join(missing)}")
        rv = np.column_stack([values(data, idx[c], units, f"{body} {c}") for c in ("RX", "RY", "RZ")])
        pos = np.column_stack([values(data, idx[c], units, f"{body} {c}") for c in ("TX", "TY", "TZ")])
        xy, theta = planar_pose(pos, _quaternions(rv, lambda R, v: R.from_rotvec(v)))
    else:
        if "Trajectories" not in sections:
            raise LogError(f"{path}: no Segments, Objects or Trajectories section")
        if markers is None or len(markers) != 2:
            raise LogError(f"{path}: a Trajectories export needs --markers FRONT,BACK (two markers of {body!r})")
        rate, owner, cols, units, data = columns("Trajectories")
        pts = []
        for m in markers:
            want = f"{body}:{m}"
            js = [j for j, o in enumerate(owner) if o == want]
            if len(js) < 3:
                held = sorted(set(o for o in owner if o.startswith(f"{body}:")))
                raise LogError(f"{path}: no marker {want!r} in Trajectories; {body!r} has "
                               f"{brief(', '.join(held)) or 'no markers'}")
            pts.append(np.column_stack([values(data, j, units, f"{want} {cols[j]}") for j in js[:3]]))
        front, back = pts
        d = front - back
        theta, xy = np.arctan2(d[:, 1], d[:, 0]), 0.5 * (front + back)[:, :2]
    if not (math.isfinite(rate) and rate > 0):
        raise LogError(f"{path}: the frame rate line of the export is not a number > 0")
    t = np.array([_float(r[0]) if r else math.nan for r in data]) / rate  # frame number / frame rate
    labels = _interval_labels(t, commands, label, str(path))
    return runs_from_samples(path.name, t, xy[:, 0], xy[:, 1], theta, labels, gap_s)


# -- the runtime's log ----------------------------------------------------------------------------
def read_runtime_log(path, gap_s: float = RUNTIME_INTERVAL_S) -> list[Run]:
    """Runs from ``srhc-robot --log``: the commands it sent, each governing until the next pose."""
    path = Path(path)
    rows = read_csv_rows(path)
    if not rows or tuple(rows[0][:8]) != LOG_COLUMNS[:8]:
        raise LogError(f"{path}: not an srhc-robot log (header wall_s,t,x,y,theta,leg,omega,command,…)")
    data = [r for r in rows[1:] if len(r) >= 8 and r[7] != "event"]
    cols = [np.array([_float(r[i]) for r in data]) for i in (1, 2, 3, 4)]
    return runs_from_samples(path.name, *cols, [r[7] for r in data], gap_s)


# -- any of them -----------------------------------------------------------------------------------
def log_format(path) -> str:
    """``bag``, ``motive``, ``vicon``, ``runtime`` or ``csv`` (the package's own) for ``path``."""
    path = Path(path)
    if path.is_dir() or path.suffix.lower() in BAG_SUFFIXES:
        return "bag"
    try:
        with open(path, encoding="utf-8-sig", errors="replace") as fh:
            first = fh.readline()
    except OSError:
        return "csv"  # read_logs names the problem
    cell = first.split(",")[0].strip()
    if cell == "Format Version":
        return "motive"
    if cell in VICON_SECTIONS:
        return "vicon"
    if first.startswith("wall_s,t,x,y,theta,leg"):
        return "runtime"
    return "csv"


def read_lab_logs(paths, *, topic=None, command_topic=None, child_frame=None, commands=None, label=None, body=None,
                  markers=None, up_axis=None, units="mm", angles="rad", gap_s: float = 1.0) -> list[Run]:
    """Runs from logs in any of the formats of the module docstring (each file's own)."""
    runs = []
    for path in paths:
        fmt = log_format(path)
        if fmt == "csv":
            runs += read_logs([path], units=units, angles=angles)
        elif fmt == "runtime":
            runs += read_runtime_log(path, min(gap_s, RUNTIME_INTERVAL_S))
        elif fmt == "bag":
            runs += read_bag(path, topic, command_topic, commands, label, child_frame, gap_s)
        else:
            if not body:
                raise LogError(f"{path}: a {'Motive' if fmt == 'motive' else 'Vicon'} export needs --body NAME")
            if fmt == "motive":
                runs += read_motive_csv(path, body, commands, label, up_axis, gap_s)
            else:
                runs += read_vicon_csv(path, body, markers, commands, label, gap_s)
    if not runs:
        raise LogError(f"{', '.join(map(str, paths))}: no run of a labelled command with two samples or more")
    return runs
