"""MCAP files for Foxglove (srhc_pde/viz): every message read back with an MCAP reader, decoded
with the schema it was written with, and checked against its source."""

import json
import math
import sys

import numpy as np
import pytest
from shapely.geometry import Polygon

import srhc_pde
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.errors import ArgumentError
from srhc_pde.core.geometry import Pose
from srhc_pde.core.legs import Leg
from srhc_pde.montecarlo.missionsim import simulate_mission

pytest.importorskip("foxglove")
mcap_reader = pytest.importorskip("mcap.reader")
protobuf_decoder = pytest.importorskip("mcap_protobuf.decoder")

from srhc_pde.viz import RUN_GAP_S, TOPICS, field_topic, write_scene_mcap  # noqa: E402


def read_mcap(path):
    """{topic: [(schema name, encoding, log_time, decoded message)]}."""
    out, protobuf = {}, protobuf_decoder.DecoderFactory()
    with open(path, "rb") as f:
        for schema, channel, message in mcap_reader.make_reader(f).iter_messages(log_time_order=False):
            if channel.message_encoding == "json":
                decoded = json.loads(message.data)
            else:
                decoded = protobuf.decoder_for(channel.message_encoding, schema)(message.data)
            out.setdefault(channel.topic, []).append((schema.name, schema.encoding, message.log_time, decoded))
    return out


@pytest.fixture(scope="module")
def scene(tmp_path_factory, domains, model):
    """Two legs (the straight domain, the second turned by 90° and moved), three recorded runs."""
    field = srhc_pde.solve_field(domains["straight"], model, h=4.0, n_theta=16)
    legs = [Leg(field, Pose(0.0, 0.0, 0.0), "0:straight"), Leg(field, Pose(200.0, 0.0, math.pi / 2), "1:straight")]
    profile = srhc_pde.load_profile("octoroach")
    mc = simulate_mission(SwitchingController(legs, profile), legs, model, (0.0, 0.0, 0.1), 6, hold_s=1 / 3,
                          seed=1, record=3)
    assert mc.success[:3].any() and any((run["leg"] == 1).any() for run in mc.trajectories)  # both legs flown
    arena = Polygon([(-150, -80), (300, -80), (300, 300), (-150, 300)], [[(100, 150), (150, 150), (150, 200)]])
    path = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 200.0]])
    out = tmp_path_factory.mktemp("viz") / "plan.mcap"
    write_scene_mcap(out, legs, profile, mc.trajectories, mc.success[:3], arena_free=arena, arena_source="test",
                     path_mm=path, waypoints_mm=path, start_ns=10**18)
    return {"legs": legs, "profile": profile, "runs": mc.trajectories, "success": mc.success[:3], "arena": arena,
            "path": path, "file": out, "read": read_mcap(out)}


def _points(line):
    return np.array([[p.x, p.y] for p in line.points]) * 1000.0  # metres → mm


def _yaw(q):
    return 2.0 * math.atan2(q.z, q.w)


def test_every_topic_with_its_schema(scene):
    got = scene["read"]
    fields = [field_topic(i, d) for i in range(2) for d in (0, 90, 180, 270)]
    assert set(got) == {t for t in TOPICS if "<" not in t and t != "/events"} | set(fields)  # no events here
    names = {t: {m[0] for m in msgs} for t, msgs in got.items()}
    assert names["/arena"] == {"foxglove.SceneUpdate"} and names["/robot/pose"] == {"foxglove.PoseInFrame"}
    assert names[fields[0]] == {"foxglove.Grid"}
    assert names["/robot/command"] == {"srhc_pde.Command"} and names["/robot/outcome"] == {"srhc_pde.Outcome"}
    assert all(m[3].frame_id == "world" for t in ("/robot/pose", fields[0]) for m in got[t])
    assert not list(scene["file"].parent.glob(".*"))  # no partial files left
    layout = json.loads(scene["file"].with_name("plan.layout.json").read_text())
    panel = layout["content"]["items"][0]["content"]
    assert panel["panelType"] == "ThreeDee" and set(fields[::4]) <= set(panel["config"]["topics"])
    assert "/robot/command.name" in json.dumps(layout)


def test_arena_plan_and_legs_in_metres(scene):
    got = scene["read"]
    (ent,) = got["/arena"][0][3].entities
    rings = [np.asarray(scene["arena"].exterior.coords)[:-1], np.asarray(scene["arena"].interiors[0].coords)[:-1]]
    assert len(ent.lines) == 2
    for line, ring in zip(ent.lines, rings):
        np.testing.assert_allclose(_points(line), ring, atol=1e-9)
    path = {e.id: e for e in got["/plan"][0][3].entities}
    np.testing.assert_allclose(_points(path["path"].lines[0]), scene["path"], atol=1e-9)
    np.testing.assert_allclose([[s.pose.position.x * 1e3, s.pose.position.y * 1e3] for s in path["waypoints"].spheres],
                               scene["path"], atol=1e-9)
    ents = got["/legs"][0][3].entities
    for i, (ent, leg) in enumerate(zip(ents, scene["legs"])):
        meta = {kv.key: kv.value for kv in ent.metadata}
        assert ent.id == f"leg_{i}" and meta["leg"] == str(i) and meta["name"] == leg.name
        goal = _points(ent.lines[-1])  # the goal circle, in the world
        np.testing.assert_allclose(np.hypot(*(goal - leg.goal_world()).T), leg.field.domain.goal.radius, rtol=1e-9)
        loop = leg.pose.points_to_world(np.asarray(leg.field.domain.region.loops[0]))
        np.testing.assert_allclose(_points(ent.lines[0]), loop, atol=1e-9)


def test_fields_are_g_at_known_nodes(scene):
    got = scene["read"]
    for i, leg in enumerate(scene["legs"]):
        grid, g = leg.field.grid, leg.field.g
        for deg in (0, 90, 180, 270):
            msg = got[field_topic(i, deg)][0][3]
            k = int(round((math.radians(deg) - leg.pose.phi) / grid.dtheta)) % grid.n_theta
            data = np.frombuffer(msg.data, dtype="<f4").reshape(grid.ny, grid.nx)
            np.testing.assert_array_equal(data, g[:, :, k].T.astype(np.float32))
            assert msg.column_count == grid.nx and msg.cell_size.x == pytest.approx(grid.h / 1000)
            # the centre of cell (a, b) is node (a, b) in the world
            a, b = 3, 5
            c, s = math.cos(_yaw(msg.pose.orientation)), math.sin(_yaw(msg.pose.orientation))
            u, v = (a + 0.5) * grid.h, (b + 0.5) * grid.h
            centre = np.array([msg.pose.position.x * 1e3 + c * u - s * v, msg.pose.position.y * 1e3 + s * u + c * v])
            node = leg.pose.points_to_world(np.array([[grid.x[a], grid.y[b]]]))[0]
            np.testing.assert_allclose(centre, node, atol=1e-6)


def test_runs_played_back_one_after_another(scene):
    got = scene["read"]
    poses, cmds, outcomes = got["/robot/pose"], got["/robot/command"], got["/robot/outcome"]
    assert len(poses) == len(cmds)
    at = 0
    start = 10**18
    for r, (run, ok) in enumerate(zip(scene["runs"], scene["success"])):
        live = np.flatnonzero(np.isfinite(run["x"]) & (run["command"] >= 0))
        mine = poses[at:at + len(live)]
        xy = np.array([[m[3].pose.position.x, m[3].pose.position.y] for m in mine]) * 1e3
        np.testing.assert_allclose(xy, np.column_stack([run["x"][live], run["y"][live]]), atol=1e-9)
        yaw = np.array([_yaw(m[3].pose.orientation) for m in mine])
        np.testing.assert_allclose(np.angle(np.exp(1j * (yaw - run["theta"][live]))), 0.0, atol=1e-9)
        times = np.array([m[2] for m in mine])
        np.testing.assert_allclose((times - times[0]) / 1e9, run["t"][live] - run["t"][live[0]], atol=1e-8)
        assert times[0] >= start
        for m, i in zip(cmds[at:at + len(live)], live):
            c = scene["profile"].commands[run["command"][i]]
            rec = m[3]
            assert rec["timestamp"]["sec"] * 10**9 + rec["timestamp"]["nsec"] == m[2]  # its own time stamp
            assert rec["run"] == r and rec["leg"] == run["leg"][i] and rec["name"] == c.name
            assert (rec["left_gain"], rec["right_gain"]) == tuple(c.gains)
            leg = scene["legs"][rec["leg"]]
            want = leg.field.omega(leg.pose.to_local(np.array([[run["x"][i], run["y"][i], run["theta"][i]]])))[0]
            assert rec["omega"] == pytest.approx(want, abs=1e-12)
        assert outcomes[r][3]["run"] == r and outcomes[r][3]["success"] == bool(ok)
        start = times[-1] + int(RUN_GAP_S * 1e9)
        at += len(live)
    assert at == len(poses)
    # the trail: cleared at each run's first step, then one segment a step, from the last pose to this one
    trail = got["/robot/trail"]
    assert len(trail) == len(poses)
    for (_, _, _, msg), prev, now in zip(trail[1:], poses, poses[1:]):
        if msg.deletions:
            assert not msg.entities
            continue
        ends = [[prev[3].pose.position.x, prev[3].pose.position.y], [now[3].pose.position.x, now[3].pose.position.y]]
        np.testing.assert_allclose(_points(msg.entities[0].lines[0]) / 1e3, ends, atol=1e-12)
    assert sum(bool(m[3].deletions) for m in trail) == len(scene["runs"])
    fan = {e.id: e for e in got["/runs"][0][3].entities}
    assert set(fan) == {"run_0", "run_1", "run_2"}


def test_without_the_extra_a_clear_error_and_no_file(tmp_path, monkeypatch, scene):
    monkeypatch.setitem(sys.modules, "foxglove", None)
    with pytest.raises(ArgumentError, match=r"srhc-pde\[viz\]"):
        write_scene_mcap(tmp_path / "x.mcap", scene["legs"], scene["profile"])
    assert not list(tmp_path.iterdir())


def test_a_failed_write_leaves_nothing(tmp_path, scene):
    bad = [{"x": np.array([0.0]), "y": np.array([0.0])}]  # a run without its other arrays
    with pytest.raises(KeyError):
        write_scene_mcap(tmp_path / "x.mcap", scene["legs"], scene["profile"], bad, [True])
    assert not list(tmp_path.iterdir())


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """The wall course exported coarse (4 mm, 16 headings), a run log of the control loop over a few
    poses (with a malformed pose, and a last line cut short), and a station log with a bad line."""
    from srhc_robot.loop import ControlLoop

    from srhc_pde.cli import main as pde_main
    from srhc_pde.core.bundle import load_bundle
    from srhc_pde.missions.mission import relocated_mission_text

    d = tmp_path_factory.mktemp("flown")
    (d / "wc.toml").write_text(relocated_mission_text("wall_course", resolution=(4.0, 16)))
    assert pde_main(["export", str(d / "wc.toml"), "-o", str(d / "wc.npz"), "--cache", str(d / "cache")]) == 0
    b = load_bundle(d / "wc.npz")

    class Sink:
        def send(self, t, cmd, run_ms):
            return 1

    loop = ControlLoop(b.controller(), None, Sink(), log_path=d / "log.csv")
    x, y, th = b.start
    for k in range(8):
        loop.handle([f"{0.33 * k},{x + 8.0 * k},{y},{th}"] + (["garbage"] if k == 3 else []), 0)
    loop.log.close()
    with open(d / "log.csv", "a") as fh:
        fh.write("1765000000.5,2.7,40.1")  # the robot switched off mid-line
    outline = {"a": {"rings": [[[0, 0], [100, 0], [100, 50], [0, 50]]], "goal": [90, 25, 20]}}
    (d / "station.jsonl").write_text(
        json.dumps({"t": 1.0, "kind": "plan", "generation": 1, "legs": ["a"], "outlines": outline}) + "\n"
        + "not json\n"
        + json.dumps({"t": 2.0, "kind": "plan", "outlines": {"b": {"rings": [[[0, 0]]], "goal": [0, 0, 1]}}}) + "\n")
    return d, b


def test_a_robot_log_as_mcap(flown, capsys):
    import csv

    from srhc_pde.cli import main as pde_main

    d, b = flown
    out = d / "run.mcap"
    assert pde_main(["log2mcap", str(d / "log.csv"), "--bundle", str(d / "wc.npz"), "--station-log",
                     str(d / "station.jsonl"), "-o", str(out)]) == 0
    said = capsys.readouterr().out
    assert "8 control steps" in said and "skipped 1 unreadable log rows" in said and "2 unreadable station" in said
    rows = list(csv.DictReader(open(d / "log.csv")))[:-1]
    steps = [r for r in rows if r["command"] != "event"]
    got = read_mcap(out)
    poses, cmds = got["/robot/pose"], got["/robot/command"]
    assert len(poses) == len(cmds) == len(steps) == 8
    for pose, cmd, row in zip(poses, cmds, steps):
        assert pose[2] == cmd[2] == round(float(row["wall_s"]) * 1e9)
        assert pose[3].pose.position.x * 1e3 == pytest.approx(float(row["x"]), abs=1e-9)
        assert _yaw(pose[3].pose.orientation) == pytest.approx(float(row["theta"]), abs=1e-9)
        rec = cmd[3]
        assert rec["name"] == row["command"] and rec["leg"] == int(row["leg"])
        assert (rec["left_gain"], rec["right_gain"]) == (int(row["left"]), int(row["right"]))
        assert rec["omega"] == pytest.approx(float(row["omega"]))
    events = [m[3] for m in got["/events"]]
    assert all(e["timestamp"]["sec"] * 10**9 + e["timestamp"]["nsec"] == m[2] for e, m in zip(events, got["/events"]))
    events = [{k: v for k, v in e.items() if k != "timestamp"} for e in events]
    assert {"source": "station", "kind": "plan", "detail": {"generation": 1, "legs": ["a"]}} in events
    assert any(e["source"] == "robot" and "malformed" in e["detail"]["reason"] for e in events)
    assert len(got["/legs"][0][3].entities) == len(b.legs)  # the bundle's legs first
    replaced = got["/legs"][1][3]  # then the station's plan, replacing them
    assert got["/legs"][1][2] == 1_000_000_000 and [e.id for e in replaced.entities] == ["leg_a"]
    assert replaced.deletions[0].type == 1  # every earlier entity
    np.testing.assert_allclose(_points(replaced.entities[0].lines[0]), [[0, 0], [100, 0], [100, 50], [0, 50]])


def test_a_damaged_log_or_bundle_is_one_line_and_writes_nothing(flown, tmp_path, capsys):
    from srhc_pde.cli import main as pde_main

    d, _ = flown
    (tmp_path / "bad.csv").write_text("t,x,y\n1,2,3\n")
    broken = tmp_path / "broken.npz"
    broken.write_bytes((d / "wc.npz").read_bytes()[:5000])
    for log, bundle, needle in ((tmp_path / "bad.csv", d / "wc.npz", "not an srhc-robot log"),
                                (d / "log.csv", broken, "broken.npz"),
                                (tmp_path / "none.csv", d / "wc.npz", "not found")):
        assert pde_main(["log2mcap", str(log), "--bundle", str(bundle), "-o", str(tmp_path / "out.mcap")]) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1, err
        assert not list(tmp_path.glob("out.*")) and not list(tmp_path.glob(".out.*"))


def test_live_view_serves_the_scene_and_the_pose_it_was_fed(scene):
    pytest.importorskip("websockets")
    from validation.foxclient import FoxgloveClient

    from srhc_pde.live import LiveView

    view = LiveView(0)
    try:
        view.show_plan(scene["legs"], arena_free=scene["arena"], path_mm=scene["path"], waypoints_mm=scene["path"])
        client = FoxgloveClient(view.port)
        client.subscribe("/legs", "/robot/pose", "/robot/command")
        got = client.messages()
        legs = [m for t, _, m, _ in got if t == "/legs"]  # logged again for the new subscriber
        assert legs and [e.id for e in legs[-1].entities] == ["leg_0", "leg_1"]
        cmd = {"run": 0, "leg": 1, "name": "Left", "left_gain": 5, "right_gain": 9, "omega": 0.25, "rate": 0.3,
               "speed": 0.03, "reason": ""}
        assert view.step(120.0, -30.0, 2.5, cmd, ns=123_000_000_000)
        assert not view.step(float("nan"), 0.0, 0.0, cmd) and not view.step("x", 0.0, 0.0, cmd)
        got = {t: (ns, m) for t, ns, m, _ in client.messages()}
        ns, pose = got["/robot/pose"]
        assert ns == 123_000_000_000 and pose.frame_id == "world"
        assert (pose.pose.position.x, pose.pose.position.y) == pytest.approx((0.12, -0.03))
        assert _yaw(pose.pose.orientation) == pytest.approx(2.5)
        assert got["/robot/command"][1] == {**cmd, "timestamp": {"sec": 123, "nsec": 0}}
        assert view.counts["steps"] == 1 and view.counts["skipped"] == 2
        client.close()
    finally:
        view.close()


def test_watch_replays_poses_through_the_bundles_controller(flown, tmp_path):
    from srhc_pde.live import watch

    d, b = flown
    x, y, th = b.start
    lines = [f"{0.33 * k},{x + 8.0 * k},{y},{th}" for k in range(5)] + ["garbage", f"2.0,nan,{y},{th}"]
    (tmp_path / "poses.csv").write_text("t,x,y,theta\n" + "\n".join(lines) + "\n")
    counts = watch(f"replay:{tmp_path / 'poses.csv'}?speed=0", d / "wc.npz", port=0, max_wall_s=20)
    assert counts["steps"] == 5 and counts["skipped"] == 2
