"""Lab data in: ROS bags, Motive and Vicon exports and the runtime's log identify like the package's
CSV of the same samples; errors name what the file holds; live poses from the motion-capture library."""

import subprocess
import sys
import warnings

import numpy as np
import pytest
from conftest import ROOT
from validation.labfiles import (TRUE, all_formats, trajectories, write_bag, write_motive, write_motive_121, write_vicon,
                                 write_vicon_tracker)

from srhc_pde.cli import main
from srhc_pde.lab.readers import LogError
from srhc_pde.lab.identify import identify
from srhc_pde.lab.readers import read_lab_logs, runs_from_samples
from srhc_pde.missions.mission import relocated_mission_text

pytest.importorskip("rosbags")


@pytest.fixture(scope="module")
def formats(tmp_path_factory):
    runs = trajectories(seed=2, n_runs=4, duration=8.0)
    return runs, all_formats(tmp_path_factory.mktemp("lab"), runs)


def test_every_format_identifies_as_the_package_csv(formats):
    """Each format, written from the same samples, gives the same runs and the same estimates
    (to rounding: the files carry 9-12 digits), and the estimates are near the known values."""
    runs, files = formats
    ref_paths, ref_opts = files["package CSV"]
    ref_runs = read_lab_logs(ref_paths, **ref_opts)
    ref = identify(ref_runs, bootstrap=40)
    assert len(ref_runs) == len(runs) and abs(ref.v - 20.0) < 0.5 and abs(ref.sigma - 0.25) < 0.03
    for lab, (rate, speed) in TRUE.items():  # 32 s per command: sd(rate) = 0.25 / sqrt(32) = 0.044
        assert abs(ref.commands[lab]["rate"] - rate) < 4 * 0.044 and abs(ref.commands[lab]["speed"] / speed - 1) < 0.03
    for name, (paths, opts) in files.items():
        got_runs = read_lab_logs(paths, **opts)
        assert [(r.label, len(r.t)) for r in got_runs] == [(r.label, len(r.t)) for r in ref_runs], name
        got = identify(got_runs, bootstrap=40)
        assert got.v == pytest.approx(ref.v, rel=1e-6) and got.sigma == pytest.approx(ref.sigma, rel=1e-6), name
        assert got.v_ci == pytest.approx(ref.v_ci, rel=1e-6), name
        for lab, c in ref.commands.items():
            assert got.commands[lab]["rate"] == pytest.approx(c["rate"], rel=1e-6, abs=1e-9), (name, lab)


def test_a_label_governs_until_the_next_labelled_sample():
    """The runtime's rule: the command sent at a pose holds until the next pose, so a run ends on the
    first sample of the next command; Stop and unlabelled samples, gaps and non-finite samples split."""
    t = np.arange(10.0) * 0.3
    x = np.arange(10.0)
    labels = ["A", "A", "B", "B", "B", "Stop", "A", "", "A", "A"]
    runs = runs_from_samples("s", t, x, 0 * x, 0 * x, labels, gap_s=0.5)
    assert [(r.label, list(r.x)) for r in runs] == [("A", [0, 1, 2]), ("B", [2, 3, 4, 5]), ("A", [8, 9])]
    x[3] = np.nan
    assert [list(r.x) for r in runs_from_samples("s", t, x, 0 * x, 0 * x, labels, 0.5)] == [[0, 1, 2], [4, 5], [8, 9]]
    t[9] = t[8] + 1.0  # a gap
    assert [list(r.x) for r in runs_from_samples("s", t, x, 0 * x, 0 * x, labels, 0.5)][-1:] == [[4, 5]]


def test_lab_errors_name_what_the_file_holds(formats, tmp_path):
    runs, files = formats
    bag = files["ROS 2 bag (db3), TransformStamped"][0][0]
    with pytest.raises(LogError, match=r"no topic '/pose'; the bag holds /vicon/octoroach \(geometry_msgs/msg/"
                                       r"TransformStamped\), /octoroach/command"):
        read_lab_logs([bag], topic="/pose", command_topic="/octoroach/command")
    with pytest.raises(LogError, match="is std_msgs/msg/String; a pose topic is one of"):
        read_lab_logs([bag], topic="/octoroach/command")
    with pytest.raises(LogError, match="--commands FILE"):
        read_lab_logs([bag], topic="/vicon/octoroach")
    tf = files["ROS 2 bag (mcap), TFMessage"][0][0]
    with pytest.raises(LogError, match="give --child-frame, one of octoroach, table"):
        read_lab_logs([tf], topic="/vicon/octoroach", command_topic="/octoroach/command", child_frame="robot")
    motive = files["Motive CSV, quaternion"][0][0]
    with pytest.raises(LogError, match="no rigid body 'roach'; the export holds octoroach, wand"):
        read_lab_logs([motive], body="roach", label="Straight")
    with pytest.raises(LogError, match="needs --body"):
        read_lab_logs([motive], label="Straight")
    bad_units = tmp_path / "units.csv"
    bad_units.write_text(motive.read_text().replace("Meters", "Furlongs", 1))
    with pytest.raises(LogError, match="'Length Units' is 'Furlongs'"):
        read_lab_logs([bad_units], body="octoroach", label="Straight")
    vicon = files["Vicon CSV, Trajectories"][0][0]
    with pytest.raises(LogError, match="no marker 'octoroach:nose'.*octoroach:back, octoroach:front"):
        read_lab_logs([vicon], body="octoroach", markers=("nose", "back"), label="Straight")
    # a position beyond float range once in mm (found by the long fuzz run): that sample is dropped
    # like a blank one, without numpy's overflow warning
    lines = motive.read_text().splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith("0,"))
    cells = lines[first].split(",")
    cells[-3] = "1e308"
    huge = tmp_path / "huge.csv"
    huge.write_text("\n".join(lines[:first] + [",".join(cells)] + lines[first + 1:]) + "\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        got = read_lab_logs([huge], body="octoroach", label="Straight")
    assert sum(len(r.t) for r in got) == sum(len(r.t) for r in read_lab_logs([motive], body="octoroach",
                                                                           label="Straight")) - 1


def test_identify_cli_reads_a_bag_and_says_what_is_missing(formats, tmp_path, capsys, monkeypatch):
    runs, files = formats
    bag = files["ROS 1 bag, PoseStamped"][0][0]
    out = tmp_path / "P.toml"
    assert main(["identify", str(bag), "--topic", "/vicon/octoroach", "--command-topic", "/octoroach/command",
                 "-o", str(out)]) == 0
    text = out.read_text()
    assert "[model]" in text and "Clockwise" in text
    monkeypatch.setitem(sys.modules, "rosbags", None)  # as if the extra were not installed
    monkeypatch.setitem(sys.modules, "rosbags.highlevel", None)
    assert main(["identify", str(bag), "--topic", "/vicon/octoroach", "-o", str(tmp_path / "Q.toml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("reading ROS bags needs rosbags: install 'srhc-pde[ros]'") and len(err) == 1


def test_euler_orders_and_vicon_objects(tmp_path):
    """Motive Euler ZYX and a Vicon Tracker ``Objects`` section give the quaternion's headings."""
    runs = trajectories(seed=4, n_runs=1, duration=4.0)
    ref = read_lab_logs([write_motive(tmp_path / "q.csv", runs)], body="octoroach", label="Straight")
    for path, opts in ((write_motive(tmp_path / "e.csv", runs, "ZYX"), {"body": "octoroach"}),
                       (write_vicon(tmp_path / "o.csv", runs, "Objects"), {"body": "octoroach"})):
        got = read_lab_logs([path], label="Straight", **opts)
        for a, b in zip(ref, got):
            assert np.allclose(a.theta, b.theta, atol=1e-9) and np.allclose(a.x, b.x, atol=1e-6)


def test_vendor_layouts_motive_121_and_vicon_tracker_names(tmp_path):
    """A Motive 1.21 export (BOM, CRLF, unlabelled Type/Name/ID rows) is read by position; a Vicon
    Tracker object named ``Global Angle QBii:QBii`` answers to ``--body QBii``; both give the
    samples of the 1.23 layout."""
    runs = trajectories(seed=5, n_runs=1, duration=4.0)
    ref = read_lab_logs([write_motive(tmp_path / "q.csv", runs)], body="octoroach", label="Straight")
    old = write_motive_121(tmp_path / "old.csv", runs)
    assert old.read_bytes()[:3] == b"\xef\xbb\xbf" and b"\r\n" in old.read_bytes()
    tracker = write_vicon_tracker(tmp_path / "tracker.csv", runs)
    for path, body in ((old, "octoroach"), (tracker, "QBii"), (tracker, "Global Angle QBii")):
        got = read_lab_logs([path], body=body, label="Straight")
        assert len(got) == len(ref)
        for a, b in zip(ref, got):
            assert np.allclose(a.theta, b.theta, atol=1e-6) and np.allclose(a.x, b.x, atol=1e-3)
    with pytest.raises(LogError, match="no rigid body 'robot'; the export holds octoroach, wand"):
        read_lab_logs([old], body="robot", label="Straight")
    with pytest.raises(LogError, match="no subject 'QB' in Objects; the export holds Global Angle QBii:QBii"):
        read_lab_logs([tracker], body="QB", label="Straight")


def test_identify_finds_a_rigid_body_turned_off_the_direction_of_travel(tmp_path, capsys):
    """A body whose x axis is 90 degrees off the robot's forward direction: identify refuses and
    names the offset it measured; with --heading-offset it identifies the true rates and speeds."""
    runs = trajectories(seed=6, n_runs=2, duration=8.0)
    commands = tmp_path / "commands.csv"
    commands.write_text("t_start,t_end,command\n" + "".join(f"{t[0] - 1e-6},{t[-1] + 1e-6},{lab}\n"
                                                             for lab, t, *_ in runs))
    turned = write_motive_121(tmp_path / "turned.csv", runs, heading_offset_deg=90.0)
    args = ["identify", str(turned), "--body", "octoroach", "--commands", str(commands), "-o", str(tmp_path / "P.toml")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "travel 90." in err and "--heading-offset 90." in err and err.count("\n") == 1, err
    assert not (tmp_path / "P.toml").exists()
    assert main(args + ["--heading-offset", "90"]) == 0
    out = capsys.readouterr().out
    assert "travel +0.0" in out or "travel -0.0" in out
    from srhc_pde.core.commands import load_profile

    prof = load_profile(tmp_path / "P.toml")
    assert prof.identified and abs(prof.model[0] - 20.0) < 1.0
    rates = {c.name: c.rate for c in prof.commands}
    for lab, (rate, _) in TRUE.items():
        assert abs(rates[lab] - rate) < 0.15, (lab, rates[lab], rate)


def test_runtime_log_of_a_flown_mission_reidentifies(tmp_path):
    """Fly the wall course over loopback (simulated robot with the profile's rates, σ = 0.25), then
    identify from the runtime's own log: the labels are the commands it sent."""
    from validation.simrobot import loopback

    from srhc_pde.core.commands import load_profile

    mission = relocated_mission_text("wall_course", resolution=(2.0, 32))
    (tmp_path / "wc.toml").write_text(mission)
    assert main(["export", str(tmp_path / "wc.toml"), "-o", str(tmp_path / "b.npz"), "--cache",
                 str(tmp_path / "cache")]) == 0
    total = {}
    for seed in (3, 4):
        r = loopback(tmp_path / "b.npz", workdir=tmp_path, seed=seed)
        assert r["complete"], r["stderr"]
        (tmp_path / f"run{seed}.csv").write_text("\n".join(r["log"]) + "\n")
        total[seed] = tmp_path / f"run{seed}.csv"
    res = identify(read_lab_logs(list(total.values())), bootstrap=100)
    prof = load_profile("octoroach")
    assert res.sigma_ci[0] - 0.03 <= 0.25 <= res.sigma_ci[1] + 0.03, res.sigma
    for c in prof.commands:
        if c.name in res.commands and res.commands[c.name]["time_s"] > 10:
            got = res.commands[c.name]
            sd = 0.25 / np.sqrt(got["time_s"])
            assert abs(got["rate"] - c.rate) < 4 * sd + 0.02, (c.name, got["rate"], c.rate)
            assert abs(got["speed"] / c.speed - 1) < 0.15, (c.name, got["speed"], c.speed)


def test_mocap_pose_source_with_the_librarys_mock(tmp_path):
    """``--pose mocap:mock?...``: the library's simulated backend, a body at the start pose: the robot
    gets commands; a body the system does not see gets only the stale-pose watchdog's Stops."""
    pytest.importorskip("motioncapture")
    import math

    from srhc_pde.core.bundle import load_bundle

    b = bundle_for_mocap(tmp_path)
    x, y, th = load_bundle(b).start
    rb = f"octoroach({x / 1000},{y / 1000},0.0,{math.cos(th / 2)},0,0,{math.sin(th / 2)})"
    for body, want in (("octoroach", "moving"), ("other", "stopped")):
        out = subprocess.run([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(b), "--pose",
                              f"mocap:mock?body={body}&rigid_bodies={rb}", "--commands", "stdout", "--max-wall", "2.5"],
                             capture_output=True, text=True, cwd=ROOT, timeout=60)
        assert out.returncode == 0, out.stderr
        names = [line.split(",")[1] for line in out.stdout.splitlines()]
        if want == "moving":
            assert len(names) > 50 and names[0] != "Stop" and names[-1] == "Stop", names[:5]
        else:
            assert set(names) == {"Stop"} and "; 0 poses," in out.stderr, out.stderr


def bundle_for_mocap(tmp_path):
    mission = relocated_mission_text("wall_course", resolution=(4.0, 16))
    (tmp_path / "wc.toml").write_text(mission)
    assert main(["export", str(tmp_path / "wc.toml"), "-o", str(tmp_path / "m.npz"), "--cache",
                 str(tmp_path / "cache")]) == 0
    return tmp_path / "m.npz"


def test_bags_of_both_serializations_and_storages(tmp_path):
    """ROS 1 (its own serialization) and ROS 2 (CDR; sqlite3 and mcap storage), each pose type."""
    runs = trajectories(seed=5, n_runs=1, duration=3.0)
    ref = None
    for kind in ("pose", "transform", "tf", "odom"):
        for ros1, storage in ((True, None), (False, "sqlite3"), (False, "mcap")):
            if ros1 and kind == "tf":
                continue  # tf2_msgs is a ROS 2 name; ROS 1's tf/tfMessage is not read
            path = write_bag(tmp_path / f"{kind}{ros1}{storage}{'.bag' if ros1 else ''}", runs, kind, ros1, storage or "")
            got = read_lab_logs([path], topic="/vicon/octoroach", command_topic="/octoroach/command",
                                child_frame="octoroach")
            ref = ref or got
            assert [r.label for r in got] == [r.label for r in ref] and all(
                np.allclose(a.theta, b.theta) and np.allclose(a.x, b.x) for a, b in zip(got, ref)), (kind, ros1, storage)
