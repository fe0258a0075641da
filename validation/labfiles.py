"""Lab files written from trajectories whose parameters are known (tests and ``validation/labdata_check.py``).

:func:`trajectories` simulates open-loop runs of known commands; the writers put the same samples
in the package's CSV, ROS bags (through ``rosbags``' own writers), Motive and Vicon CSV exports
in their documented layouts, and the runtime's log. One run after another on one clock, 2 s apart,
so runs split where the command changes.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

import srhc_pde
from srhc_pde.montecarlo.paths import simulate_open_loop

TRUE = {"Straight": (0.0, 20.0), "Clockwise": (-0.2, 17.0), "Counter-clockwise": (0.2, 17.0)}
MODEL = srhc_pde.DubinsModel(20.0, 0.25)
GAP = 2.0  # s between runs


def trajectories(seed=0, n_runs=6, duration=10.0, hz=50.0):
    """``[(label, t, x mm, y mm, theta rad)]``, runs back to back on one clock (``GAP`` s apart)."""
    rng = np.random.default_rng(seed)
    out, t0 = [], 100.0
    for r in range(n_runs):
        for lab, (rate, speed) in TRUE.items():
            t, q = simulate_open_loop([rng.uniform(-200, 200), rng.uniform(-200, 200), rng.uniform(-3, 3)], rate,
                                      speed, MODEL, duration, rng, dt=0.002, sample_dt=1 / hz)
            x, y, th = q[0].T
            th = th + rng.normal(0, 0.005, len(th))
            out.append((lab, t + t0, x + rng.normal(0, 0.5, len(x)), y + rng.normal(0, 0.5, len(y)),
                        (th + np.pi) % (2 * np.pi) - np.pi))
            t0 += duration + GAP
    return out


def write_csv(path, runs):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["run", "t", "x", "y", "theta", "command"])
        for k, (lab, t, x, y, th) in enumerate(runs):
            for row in zip(t, x, y, th):
                w.writerow([k, *(f"{v:.9f}" for v in row), lab])
    return path


def write_intervals(path, runs):
    """The commands as ``t_start,t_end,command`` intervals (each run's, closed at its last sample)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_start", "t_end", "command"])
        for lab, t, *_ in runs:
            w.writerow([f"{t[0]:.9f}", f"{t[-1] + 1e-6:.9f}", lab])
    return path


def write_bag(path, runs, kind="pose", ros1=False, storage="sqlite3"):
    """A bag of the runs on ``/vicon/octoroach`` and the labels on ``/octoroach/command``.

    ``kind``: ``pose`` (PoseStamped), ``transform`` (TransformStamped), ``tf`` (TFMessage, the robot
    as child frame ``octoroach`` beside a second transform) or ``odom`` (Odometry).
    """
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]

    def header(t):
        stamp = Time(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
        return T["std_msgs/msg/Header"](0, stamp, "world") if ros1 else T["std_msgs/msg/Header"](stamp, "world")

    def quat(th):
        return T["geometry_msgs/msg/Quaternion"](0.0, 0.0, math.sin(th / 2), math.cos(th / 2))

    def transform(t, x, y, th, child):
        tr = T["geometry_msgs/msg/Transform"](T["geometry_msgs/msg/Vector3"](x / 1000, y / 1000, 0.01), quat(th))
        return T["geometry_msgs/msg/TransformStamped"](header(t), child, tr)

    def message(t, x, y, th):
        pose = T["geometry_msgs/msg/Pose"](T["geometry_msgs/msg/Point"](x / 1000, y / 1000, 0.01), quat(th))
        if kind == "pose":
            return T["geometry_msgs/msg/PoseStamped"](header(t), pose)
        if kind == "transform":
            return transform(t, x, y, th, "octoroach")
        if kind == "tf":
            return T["tf2_msgs/msg/TFMessage"]([transform(t, 0.0, 0.0, 0.0, "table"), transform(t, x, y, th, "octoroach")])
        cov = np.zeros(36)
        return T["nav_msgs/msg/Odometry"](header(t), "octoroach", T["geometry_msgs/msg/PoseWithCovariance"](pose, cov),
                                         T["geometry_msgs/msg/TwistWithCovariance"](
                                             T["geometry_msgs/msg/Twist"](T["geometry_msgs/msg/Vector3"](0, 0, 0),
                                                                          T["geometry_msgs/msg/Vector3"](0, 0, 0)), cov))

    msgtype = {"pose": "geometry_msgs/msg/PoseStamped", "transform": "geometry_msgs/msg/TransformStamped",
               "tf": "tf2_msgs/msg/TFMessage", "odom": "nav_msgs/msg/Odometry"}[kind]
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr
    if ros1:
        from rosbags.rosbag1 import Writer
        writer = Writer(path)
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer
        writer = Writer(path, version=8, storage_plugin=getattr(StoragePlugin, storage.upper()))
    with writer as w:
        pose_conn = w.add_connection("/vicon/octoroach", msgtype, typestore=ts)
        cmd_conn = w.add_connection("/octoroach/command", "std_msgs/msg/String", typestore=ts)
        for lab, t, x, y, th in runs:
            ns = lambda v: int(round(v * 1e9))  # noqa: E731  (the bag's receive time: the pose time)
            w.write(cmd_conn, ns(t[0]) - 1000, serialize(T["std_msgs/msg/String"](lab), "std_msgs/msg/String"))
            for row in zip(t, x, y, th):
                w.write(pose_conn, ns(row[0]), serialize(message(*row), msgtype))
    return path


def write_motive(path, runs, rotation="Quaternion"):
    """A Motive CSV export (Y up, metres): the rigid body ``octoroach`` and a second one, ``wand``,
    and a blank (occluded) frame between runs."""
    rot_axes = ["X", "Y", "Z", "W"] if rotation == "Quaternion" else list(rotation)
    cols = len(rot_axes) + 3
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["Format Version", "1.23", "Take Name", "Take 1", "Capture Frame Rate", "50.000000",
                    "Export Frame Rate", "50.000000", "Total Frames in Take", "0", "Rotation Type", rotation,
                    "Length Units", "Meters", "Coordinate Space", "Global"])
        w.writerow([])
        w.writerow(["", "Type"] + ["Rigid Body"] * (2 * cols))
        w.writerow(["", "Name"] + ["wand"] * cols + ["octoroach"] * cols)
        w.writerow(["", "ID"] + ["2"] * cols + ["1"] * cols)
        w.writerow(["", ""] + (["Rotation"] * len(rot_axes) + ["Position"] * 3) * 2)
        w.writerow(["Frame", "Time (Seconds)"] + (rot_axes + ["X", "Y", "Z"]) * 2)
        frame = 0
        for lab, t, x, y, th in runs:
            for ti, xi, yi, thi in zip(t, x, y, th):
                if rotation == "Quaternion":
                    rot = [0.0, math.sin(thi / 2), 0.0, math.cos(thi / 2)]  # about y (up)
                else:
                    angles = {"X": 0.0, "Y": math.degrees(thi), "Z": 0.0}
                    rot = [angles[a] for a in rotation]
                pos = [xi / 1000, 0.01, -yi / 1000]  # y up: the ground plane is (x, -z)
                w.writerow([frame, f"{ti:.9f}"] + ["0"] * cols + [f"{v:.12f}" for v in rot + pos])
                frame += 1
            w.writerow([frame, f"{t[-1] + 1.0:.9f}"] + [""] * (2 * cols))  # occluded
            frame += 1
    return path


def write_vicon(path, runs, section="Segments", rate=50.0):
    """A Vicon CSV export: a ``Segments`` (or ``Objects``) pose of ``octoroach`` (helical angles in
    degrees, mm), or ``Trajectories`` of its markers ``front`` and ``back`` 30 mm either side of the
    centre. Frame numbers are the sample times times ``rate``."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([section])
        w.writerow([f"{rate:g}"])
        if section == "Trajectories":
            w.writerow(["", "", "octoroach:front", "", "", "octoroach:back", "", ""])
            w.writerow(["Frame", "Sub Frame", "X", "Y", "Z", "X", "Y", "Z"])
            w.writerow(["", "", "mm", "mm", "mm", "mm", "mm", "mm"])
        else:
            w.writerow(["", "", "octoroach:octoroach", "", "", "", "", ""])
            w.writerow(["Frame", "Sub Frame", "RX", "RY", "RZ", "TX", "TY", "TZ"])
            w.writerow(["", "", "deg", "deg", "deg", "mm", "mm", "mm"])
        for lab, t, x, y, th in runs:
            for ti, xi, yi, thi in zip(t, x, y, th):
                frame = int(round(ti * rate))
                if section == "Trajectories":
                    c, s = 30 * math.cos(thi), 30 * math.sin(thi)
                    cells = [xi + c, yi + s, 10.0, xi - c, yi - s, 10.0]
                else:
                    cells = [0.0, 0.0, math.degrees(thi), xi, yi, 10.0]
                w.writerow([frame, 0] + [f"{v:.9f}" for v in cells])
    return path


def write_motive_121(path, runs, heading_offset_deg=0.0):
    """A Motive 1.21 export as that version writes it: a UTF-8 BOM, CRLF line ends, and Type, Name
    and ID rows whose first two cells are blank (no row labels); the rigid body ``octoroach``
    (quaternions, y up, metres) beside ``wand``. With ``heading_offset_deg`` the body's x axis is
    turned that far from the robot's forward direction (the recorded heading is the true one minus it)."""
    cols = 7
    off = math.radians(heading_offset_deg)
    with open(path, "w", newline="", encoding="utf-8-sig") as fh:
        w = csv.writer(fh, lineterminator="\r\n")
        w.writerow(["Format Version", "1.21", "Take Name", "Take 2019-03-01", "Capture Frame Rate", "50.000000",
                    "Export Frame Rate", "50.000000", "Capture Start Time", "2019-03-01 10.00.00.000 AM",
                    "Total Frames in Take", "0", "Total Exported Frames", "0", "Rotation Type", "Quaternion",
                    "Length Units", "Meters", "Coordinate Space", "Global"])
        w.writerow([])
        w.writerow(["", ""] + ["Rigid Body"] * (2 * cols))
        w.writerow(["", ""] + ["wand"] * cols + ["octoroach"] * cols)
        w.writerow(["", ""] + ["2"] * cols + ["1"] * cols)
        w.writerow(["", ""] + (["Rotation"] * 4 + ["Position"] * 3) * 2)
        w.writerow(["Frame", "Time (Seconds)"] + (["X", "Y", "Z", "W", "X", "Y", "Z"]) * 2)
        frame = 0
        for lab, t, x, y, th in runs:
            for ti, xi, yi, thi in zip(t, x, y, th):
                body = thi - off
                rot = [0.0, math.sin(body / 2), 0.0, math.cos(body / 2)]
                w.writerow([frame, f"{ti:.6f}"] + ["0"] * cols + [f"{v:.10f}" for v in rot + [xi / 1000, 0.01, -yi / 1000]])
                frame += 1
            w.writerow([frame, f"{t[-1] + 1.0:.6f}"] + [""] * (2 * cols))
            frame += 1
    return path


def write_vicon_tracker(path, runs, name="QBii", rate=100.0):
    """A Vicon Tracker 3 export: an ``Objects`` section whose object is named ``Global Angle
    NAME:NAME``, as Tracker names them, with CRLF line ends."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\r\n")
        w.writerow(["Objects"])
        w.writerow([f"{rate:g}"])
        w.writerow(["", "", f"Global Angle {name}:{name}", "", "", "", "", ""])
        w.writerow(["Frame", "Sub Frame", "RX", "RY", "RZ", "TX", "TY", "TZ"])
        w.writerow(["", "", "deg", "deg", "deg", "mm", "mm", "mm"])
        for lab, t, x, y, th in runs:
            for ti, xi, yi, thi in zip(t, x, y, th):
                w.writerow([int(round(ti * rate)), 0] + [f"{v:.9f}" for v in (0.0, 0.0, math.degrees(thi), xi, yi, 10.0)])
    return path


def write_runtime_log(path, runs):
    """The runtime's log of the runs: each sample a row with its run's command, then a Stop row at
    the run's last sample (the robot stopped there), and an event row between runs."""
    from srhc_robot.loop import LOG_COLUMNS

    with open(path, "w", newline="") as fh:
        fh.write(",".join(LOG_COLUMNS) + "\n")
        for lab, t, x, y, th in runs:
            for k, row in enumerate(zip(t, x, y, th)):
                name = "Stop" if k == len(t) - 1 else lab
                fh.write(f"{1.7e9 + row[0]:.6f},{row[0]:.9f},{row[1]:.9f},{row[2]:.9f},{row[3]:.9f},0,0.1,{name},"
                         f"80,80,\"\",120.0\n")
            fh.write(f"{1.7e9 + t[-1]:.6f},,,,,,,event,,,\"late pose ignored\",\n")
    return path


def all_formats(folder, runs) -> dict:
    """``name → (paths, identify options)`` of every format written from ``runs``."""
    folder = Path(folder)
    intervals = write_intervals(folder / "commands.csv", runs)
    bag_opts = {"topic": "/vicon/octoroach", "command_topic": "/octoroach/command"}
    return {
        "package CSV": ([write_csv(folder / "runs.csv", runs)], {}),
        "ROS 1 bag, PoseStamped": ([write_bag(folder / "r1.bag", runs, ros1=True)], bag_opts),
        "ROS 2 bag (db3), TransformStamped": ([write_bag(folder / "r2_db3", runs, "transform")], bag_opts),
        "ROS 2 bag (mcap), TFMessage": ([write_bag(folder / "r2_mcap", runs, "tf", storage="mcap")],
                                        {**bag_opts, "child_frame": "octoroach"}),
        "bare .mcap, Odometry, intervals CSV": ([next(write_bag(folder / "r2_odom", runs, "odom",
                                                                storage="mcap").glob("*.mcap"))],
                                                {"topic": "/vicon/octoroach", "commands": intervals}),
        "Motive CSV, quaternion": ([write_motive(folder / "motive_q.csv", runs)],
                                   {"body": "octoroach", "commands": intervals}),
        "Motive CSV, Euler XYZ": ([write_motive(folder / "motive_e.csv", runs, "XYZ")],
                                  {"body": "octoroach", "commands": intervals}),
        "Vicon CSV, Segments": ([write_vicon(folder / "vicon_seg.csv", runs)], {"body": "octoroach",
                                                                                 "commands": intervals}),
        "Vicon CSV, Trajectories": ([write_vicon(folder / "vicon_traj.csv", runs, "Trajectories")],
                                    {"body": "octoroach", "markers": ("front", "back"), "commands": intervals}),
        "runtime log": ([write_runtime_log(folder / "robot.csv", runs)], {}),
    }
