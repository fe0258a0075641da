"""The robot runtime: bundles, radio packets, the control loop over loopback UDP."""

import socket
import math
import subprocess
import sys
import time

import numpy as np
import pytest
from conftest import ROOT
from validation.simrobot import free_udp_port, loopback, udp_receiver
from srhc_robot.radio import parse_xbee_tx_frame, thrust_payload, xbee_tx_frame

from srhc_pde.cli import main as pde_main
from srhc_pde.core.bundle import BundleError, load_bundle
from srhc_pde.missions.mission import relocated_mission_text


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """The wall course at a coarse resolution (2 mm, 32 headings), exported."""
    d = tmp_path_factory.mktemp("bundle")
    mission = relocated_mission_text("wall_course", resolution=(2.0, 32))
    mpath = d / "wc.toml"
    mpath.write_text(mission)
    out = d / "wc.npz"
    assert pde_main(["export", str(mpath), "-o", str(out), "--cache", str(d / "cache")]) == 0
    return out


def test_bundle_round_trip_and_refusals(bundle, tmp_path):
    b = load_bundle(bundle)
    assert len(b.legs) == 5 and b.feedback_hz == 3.0 and b.profile.names[2] == "Straight"
    assert len(b.manifest["fields"]) == 3  # straight stored once for its three legs
    c = b.controller()
    assert c.step(0.0, 0.0, 0.0, 0.0).name in b.profile.names
    data = bundle.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(BundleError, match="trunc.npz"):
        load_bundle(tmp_path / "trunc.npz")
    with np.load(bundle) as z:
        arrays = {k: z[k] for k in z.files}
    manifest = arrays["manifest"].copy()
    manifest[10] ^= 1
    np.savez(tmp_path / "tampered.npz", **{**arrays, "manifest": manifest})
    with pytest.raises(BundleError, match="checksum"):
        load_bundle(tmp_path / "tampered.npz")
    # a corrupted field is refused when its leg is loaded, late: the left leg (2) here
    left = arrays["field1_omega"].copy()
    left[len(left) // 2] ^= 0xFF
    np.savez(tmp_path / "late.npz", **{**arrays, "field1_omega": left})
    late = load_bundle(tmp_path / "late.npz")
    with pytest.raises(BundleError, match=r"late.npz: field 1 .*checksum"):
        late.verify()  # every record, before flying (srhc-robot and srhc-pde info run it first)
    assert b.verify() > 0.5 * bundle.stat().st_size  # the stored bytes of every record were hashed
    with pytest.raises(BundleError, match=r"late.npz: field 1 .*checksum"):
        late.legs[2].field
    c = late.controller()
    assert c.step(0.0, 0.0, 0.0, 0.0).index >= 0  # leg 0 (straight) is fine
    c.reset(2)
    cmd = c.step(450.0, 10.0, 1.5, 1.0)
    assert cmd.name == "Stop" and "leg 2 cannot be used" in cmd.reason and "late.npz" in cmd.reason
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(BundleError, match="not a srhc-pde bundle"):
        load_bundle(tmp_path / "foreign.npz")


def test_a_leg_switch_never_waits_for_the_next_legs_decode(bundle, monkeypatch):
    """The next leg decodes on a background thread; while it has not finished, the step at the
    switch answers Stop at once (it would hang here otherwise: the decode is held back), and the
    new leg is flown as soon as it is ready."""
    import threading

    from srhc_pde.core.bundle import BundleLegs

    b = load_bundle(bundle)
    gate, real = threading.Event(), BundleLegs._read

    def held_back(self, i):
        if i == 1:  # the left leg's field (leg 2)
            assert gate.wait(30)
        return real(self, i)

    monkeypatch.setattr(BundleLegs, "_read", held_back)
    c = b.controller()
    c.reset(1)  # straight leg 1: its next leg (2, left) starts decoding now and is held back
    result = []
    worker = threading.Thread(target=lambda: result.append(c.step(400.0, 0.0, 0.0, 1.0)), daemon=True)
    worker.start()  # (400, 0) is leg 1's goal centre: the switch to leg 2
    worker.join(10)
    assert not worker.is_alive(), "the step waited for the decode"
    cmd = result[0]
    assert cmd.name == "Stop" and cmd.leg == 2 and "still being decoded" in cmd.reason
    gate.set()
    assert c.wait_ready(30)
    cmd = c.step(410.0, 0.0, 0.0, 1.1)
    assert cmd.index >= 0 and cmd.leg == 2


def damaged_in_place(bundle, out, member="field1_omega.npy"):
    """``bundle`` with one byte of ``member``'s stored data flipped (the zip's CRC no longer matches)."""
    import zipfile

    with zipfile.ZipFile(bundle) as zf:
        info = zf.getinfo(member)
    data = bytearray(bundle.read_bytes())
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    data[start + info.compress_size // 2] ^= 0x01
    out.write_bytes(bytes(data))
    return out


def test_a_damaged_bundle_is_refused_before_the_first_command(bundle, tmp_path):
    bad = damaged_in_place(bundle, tmp_path / "bad.npz")
    with pytest.raises(BundleError, match=r"bad.npz: field 1 is unreadable .*CRC"):
        load_bundle(bad).verify()
    out = subprocess.run([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bad), "--pose", "stdin",
                          "--commands", "stdout"], input="0.0,0,0,0\n", capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and out.stdout == "", (out.returncode, out.stdout)
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "bad.npz: field 1" in lines[0] and "Traceback" not in out.stderr, out.stderr
    assert pde_main(["info", str(bad)]) == 2


def test_radio_packets():
    p = thrust_payload(80, 40, 500)
    assert p == bytes([0, 0x81]) + np.array([80, 500, 40, 500, 0], "<i2").tobytes()
    frame = xbee_tx_frame(p, dest=0x2052)
    assert frame[0] == 0x7E and parse_xbee_tx_frame(frame) == (0x2052, p)
    with pytest.raises(ValueError, match="checksum"):
        parse_xbee_tx_frame(frame[:-1] + bytes([frame[-1] ^ 1]))


def test_loopback_mission_reaches_final_goal(bundle, tmp_path):
    """A simulated robot process sends poses at 3 Hz (of simulated time, 10x faster in wall time)
    and applies the commands it gets back; the runtime drives it to the last goal."""
    r = loopback(bundle, tmp_path, speedup=10, seed=3)
    assert r["returncode"] == 0 and "mission complete" in r["stderr"], r["stderr"]
    assert r["complete"], r["end"]
    gx, gy, radius = r["goal"]
    assert (gx, gy) == pytest.approx((830.0, 230.0)) and radius == 20.0
    rows = r["log"]
    assert rows[0].startswith("wall_s,t,x,y,theta,leg,omega,command")
    assert any(",4," in row for row in rows) and rows[-1].split(",")[7] == "Stop"


def test_faults_end_in_stop(bundle, tmp_path):
    """Garbage, NaN, a jump and silence each give Stop (or are ignored), and valid poses resume control."""
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    rx = udp_receiver(p_cmd, 3.0)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    log = tmp_path / "faults.csv"
    robot = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--log", str(log),
                              "--timeout", "0.5", "--max-wall", "30"], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(1.0)

    def drain():
        rx.setblocking(False)
        try:
            while True:
                rx.recvfrom(256)
        except BlockingIOError:
            pass
        rx.settimeout(3.0)

    def ask(line):
        """Send a pose and return the command answering it (matched by the echoed pose time)."""
        drain()
        tx.sendto(line.encode(), ("127.0.0.1", p_pose))
        t = f"{float(line.split(',')[0]):.6f}"
        while True:
            r = rx.recvfrom(256)[0].decode().split(",")
            if r[0] == t:
                return r[1]

    assert ask("0.0,0.0,0.0,0.0") != "Stop"
    drain()
    tx.sendto(b"this is not a pose", ("127.0.0.1", p_pose))
    tx.sendto(b"1,2,3", ("127.0.0.1", p_pose))
    assert ask("0.5,nan,0.0,0.0") == "Stop"
    assert ask("1.0,3.0,0.0,0.0") != "Stop"
    assert ask("1.5,150.0,0.0,0.0") == "Stop"  # 147 mm in 0.5 s: a jump
    assert ask("2.0,151.0,0.0,0.0") != "Stop"
    drain()
    r = rx.recvfrom(256)[0].decode().split(",")  # silence: the stale-pose watchdog answers alone
    assert r[1] == "Stop" and r[0] == "2.000000"  # stamped with the last pose's time
    assert ask("2.5,-100.0,0.0,0.0") == "Stop"  # outside the domain
    assert ask("3.0,152.0,0.0,0.0") == "Stop"  # time ok, pose back: still a jump from -100
    assert ask("3.5,153.0,0.0,0.0") != "Stop"
    drain()
    robot.terminate()
    err = robot.communicate(timeout=10)[1]
    assert robot.returncode == 0, err
    assert "signal SIGTERM" in err
    assert rx.recvfrom(256)[0].decode().split(",")[1] == "Stop"  # Stop sent before exit
    text = log.read_text()
    for needle in ("malformed pose datagram", "not finite", "jumped", "stale pose", "loop ended: signal SIGTERM"):
        assert needle in text, needle


def test_bad_arguments_exit_2(tmp_path, capsys):
    from srhc_robot.cli import main

    assert main(["--bundle", str(tmp_path / "none.npz"), "--pose", "stdin", "--commands", "stdout"]) == 2
    assert "bundle not found" in capsys.readouterr().err


def test_replay_to_stdout_and_radio(bundle, tmp_path, capsys):
    """Replay a pose log as fast as possible; commands on stdout echo each pose time; the run ends
    with Stop when the log ends."""
    from srhc_robot.cli import main

    log = tmp_path / "poses.csv"
    log.write_text("t,x,y,theta\n" + "".join(f"{0.33 * i:.2f},{6.0 * i:.1f},0.0,0.0\n" for i in range(20)))
    assert main(["--bundle", str(bundle), "--pose", f"replay:{log}?speed=0", "--commands", "stdout"]) == 0
    out = [line.split(",") for line in capsys.readouterr().out.splitlines()]
    assert len(out) == 21 and [o[0] for o in out[:20]] == [f"{0.33 * i:.6f}" for i in range(20)]
    assert all(o[1] == "Straight" or o[1].endswith("clockwise") for o in out[:20]) and out[-1][1] == "Stop"
    # the radio sink writes the SET_THRUST_CLOSED_LOOP packet
    port = free_udp_port()
    rx = udp_receiver(port, 5)
    assert main(["--bundle", str(bundle), "--pose", f"replay:{log}?speed=0", "--commands",
                 f"radio+udp://127.0.0.1:{port}", "--run-ms", "400"]) == 0
    pkt = rx.recvfrom(64)[0]
    assert pkt[:2] == bytes([0, 0x81]) and np.frombuffer(pkt[2:], "<i2")[1] == 400


def test_bundle_keeps_what_the_controller_reads_bit_for_bit(bundle, tmp_path):
    """Version 2 stores ω* at the interior nodes and g only near non-interior nodes; what it loads
    is what version 1 loaded there, so the robot sends the same commands (checked at random
    states of every leg, boundary cells included)."""
    import dataclasses

    from srhc_pde.core.controller import SwitchingController
    from srhc_pde.core.grid import INTERIOR
    from srhc_pde.core.legs import Leg
    from srhc_pde.missions.fields import mission_legs
    from srhc_pde.missions.mission import load_mission

    b = load_bundle(bundle)
    text = relocated_mission_text("wall_course", resolution=(2.0, 32))
    mission_file = tmp_path / "wc.toml"
    mission_file.write_text(text)
    legs = mission_legs(load_mission(mission_file), cache_dir=bundle.parent / "cache")
    rng = np.random.default_rng(1)
    for k in (0, 2, 3):
        src, got = legs[k].field, b.legs[k].field
        interior = src.labels == INTERIOR
        om16 = np.clip(src.omega_nodes, -6e4, 6e4).astype(np.float16)
        assert np.array_equal(got.omega_nodes[interior], om16[interior])
        g1 = (np.round(np.clip(src.g, 0, 1) * 65535).astype(np.uint16) * np.float32(1 / 65535)).astype(np.float16)
        kept = ~np.isnan(got.g[interior][:, 0])
        assert 0 < kept.mean() < 1 and np.array_equal(got.g[interior][kept], g1[interior][kept])
        v1 = dataclasses.replace(src, g=g1, omega_nodes=om16, method="bundle")
        old = SwitchingController([Leg(v1, legs[k].pose)], b.profile)
        new = SwitchingController([Leg(got, legs[k].pose)], b.profile)
        d = src.domain
        x0, y0, x1, y1 = d.region.bounds
        pts = np.column_stack([rng.uniform(x0, x1, 3000), rng.uniform(y0, y1, 3000)])
        pts = pts[d.contains(pts) & ~d.goal.contains(pts)]
        for x, y in pts:
            th = rng.uniform(-np.pi, np.pi)
            w = legs[k].pose.to_world(np.array([[x, y, th]]))[0]
            old.reset()
            new.reset()
            a, c = old.step(*w, 0.0), new.step(*w, 0.0)
            assert a.name == c.name and (a.omega == c.omega or (np.isnan(a.omega) and np.isnan(c.omega))), (k, x, y)


class _Sink:
    def __init__(self):
        self.sent = []

    def send(self, t, cmd, run_ms):
        self.sent.append((t, cmd))
        return 1


def _loop(bundle, tmp_path):
    from srhc_robot.loop import ControlLoop

    b = load_bundle(bundle)
    return ControlLoop(b.controller(), None, _Sink(), log_path=tmp_path / "log.csv"), b.start


def test_pose_time_rules(bundle, tmp_path):
    """Poses that arrive together: the newest by time is stepped; a duplicate or a late datagram
    is ignored without a command; the clock going back further than the reorder window costs one
    Stop, then control resumes on the new clock; a clock jumping forward does not widen the jump
    check; every command and event is one log line."""
    loop, (x, y, th) = _loop(bundle, tmp_path)
    pose = lambda t, dx=0.0: f"{t},{x + dx},{y},{th}"  # noqa: E731
    assert loop.handle([pose(1.0, 1.0), pose(0.5)], 0).name != "Stop"
    assert loop.controller.last_t == 1.0 and loop.counts["superseded"] == 1
    assert loop.handle([pose(1.0, 1.0)], 0) is None and loop.counts["duplicates"] == 1
    assert loop.handle([pose(0.8)], 0) is None and loop.counts["out_of_order"] == 1
    assert loop.handle([pose(1.3, 2.0)], 0).name != "Stop"
    back = loop.handle([pose(-30.0, 2.0)], 0)
    assert back.name == "Stop" and "went back" in back.reason and loop.counts["clock_jumps"] == 1
    assert loop.handle([pose(-29.7, 3.0)], 0).name != "Stop"  # the new clock
    jumped = loop.handle([pose(1000.0, 150.0)], 0)  # 147 mm "in 1030 s" of pose time, a few ms of wall time
    assert jumped.name == "Stop" and "jumped 147 mm" in jumped.reason and loop.counts["clock_jumps"] == 2
    assert len(loop.sink.sent) == 5 and loop.counts["stops"] == 2
    loop.log.close()
    lines = (tmp_path / "log.csv").read_text().splitlines()
    assert len(lines) == loop.counts["log_lines"] == 1 + 5 + 3  # header, commands, events (dup, late, forward)


def test_the_heading_offset_turns_every_pose(bundle, tmp_path):
    """``--heading-offset`` (as identify measures it) is added to each pose's heading before the step."""
    from srhc_robot.loop import ControlLoop

    b = load_bundle(bundle)
    plain, turned = b.controller(), b.controller()
    loop = ControlLoop(turned, None, _Sink(), heading_offset=math.radians(30.0))
    cmd = loop.handle(["1.0,20.0,5.0,-0.2"], 0)
    expect = plain.step(20.0, 5.0, -0.2 + math.radians(30.0), 1.0)
    assert cmd.omega == expect.omega and cmd.name == expect.name
    r = subprocess.run([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose", "stdin", "--commands",
                        "stdout", "--heading-offset", "nan"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--heading-offset must be a finite number" in r.stderr


def test_stops_without_a_pose_carry_the_last_pose_time(bundle, tmp_path):
    """The stale-pose Stop and the final Stop are stamped with the last pose's time, not 0."""
    loop, (x, y, th) = _loop(bundle, tmp_path)

    class Source:
        exhausted = False

        def __init__(self):
            self.calls = 0

        def receive(self, wait):
            self.calls += 1
            if self.calls == 1:
                return [f"12.5,{x},{y},{th}"], time.perf_counter_ns()
            time.sleep(wait)
            self.exhausted = self.calls > 3
            return None

    loop.source, loop.timeout_s = Source(), 0.05
    loop.run(max_wall_s=5)
    stops = [(t, cmd.reason) for t, cmd in loop.sink.sent if cmd.name == "Stop"]
    assert any("stale pose" in r for _, r in stops) and "loop ended" in stops[-1][1]
    assert all(t == 12.5 for t, _ in stops), stops


def test_sigterm_while_loading_exits_cleanly(bundle, tmp_path):
    """A signal before the control loop starts ends the program without a traceback, exit 0
    (here while it waits to open its pose log: a FIFO nobody writes)."""
    import os

    fifo = tmp_path / "poses.fifo"
    os.mkfifo(fifo)
    robot = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"replay:{fifo}", "--commands", "stdout"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(2.0)  # imports and the bundle done; blocked opening the FIFO
    assert robot.poll() is None
    robot.terminate()
    out, err = robot.communicate(timeout=20)
    assert robot.returncode == 0 and "Traceback" not in err and out == "", err
    assert "SIGTERM outside the control loop" in err


def test_a_partial_station_plan_stops_at_its_last_goal_until_the_rest_comes(bundle):
    """A ``partial`` plan (the first new leg of a re-plan, its followers still solving) is flown at
    once; its last goal is not the final goal: Stop there, not done, until the next plan."""
    import queue

    from srhc_robot.station import LinkedController

    class Link:
        inbox: queue.Queue = queue.Queue()
        sent: list = []

        def send(self, kind, **fields):
            self.sent.append((kind, fields))

    b = load_bundle(bundle)
    legs = b.controller().legs
    link = Link()
    ctrl = LinkedController(b, link)
    link.inbox.put(("plan", {"generation": 1, "switch": "now", "partial": True, "invalidate": []}, legs[:1]))
    x0, y0, _ = legs[0].pose.to_world(np.array([[0.0, 0.0, 0.0]]))[0]
    assert ctrl.step(x0, y0, legs[0].pose.phi, 0.0).index >= 0 and ctrl.generation == 1
    gx, gy = legs[0].goal_world()
    cmd = ctrl.step(gx, gy, legs[0].pose.phi, 1.0)
    assert cmd.index < 0 and "waiting for the rest" in cmd.reason and not cmd.done and not ctrl.done
    assert ctrl.step(gx, gy, legs[0].pose.phi, 1.5).index < 0 and not ctrl.done  # still waiting
    link.inbox.put(("plan", {"generation": 2, "switch": "now", "invalidate": []}, legs[1:]))
    cmd = ctrl.step(gx, gy, legs[0].pose.phi, 2.0)
    assert cmd.index >= 0 and ctrl.generation == 2 and not ctrl.partial
    fx, fy = legs[-1].goal_world()
    ctrl.inner.leg = len(ctrl.inner.legs) - 1  # the last leg of the station's plan (legs[1:])
    assert ctrl.step(fx, fy, legs[-1].pose.phi, 3.0).done and ctrl.done  # a whole plan's last goal is final


def test_a_plan_arriving_during_a_stop_is_flown_at_once_from_the_last_pose(bundle, tmp_path):
    """While the robot stands at its controller's Stop (here: its leg invalidated), the loop looks
    for an arrived plan every ARRIVAL_POLL_S and flies it from the last pose (still the robot's)
    without waiting for the next pose; the event is one log line. No plan arrived: no step."""
    import queue

    from srhc_pde.core.legs import Leg
    from srhc_robot.loop import ARRIVAL_POLL_S, ControlLoop
    from srhc_robot.station import LinkedController

    class Link:
        def __init__(self):
            self.inbox, self.sent = queue.Queue(), []

        def send(self, kind, **fields):
            self.sent.append((kind, fields))

    b = load_bundle(bundle)
    legs = [Leg(leg.field, leg.pose, f"S{k}") for k, leg in enumerate(b.controller().legs)]  # the station's ids
    x, y, th = b.start

    class Source:
        exhausted = False

        def __init__(self, plan_at: int | None):
            self.calls, self.waits, self.plan_at = 0, [], plan_at

        def receive(self, wait):
            self.calls += 1
            self.waits.append(wait)
            if self.calls == 1:
                link.inbox.put(("invalidate", [ctrl.ids[0]]))
                return [f"1.0,{x},{y},{th}"], time.perf_counter_ns()
            if self.calls == self.plan_at:
                link.inbox.put(("plan", {"generation": 1, "switch": "now", "invalidate": []}, legs))
            self.exhausted = self.calls > 4
            return None

    for plan_at in (2, None):
        link = Link()
        ctrl = LinkedController(b, link)
        loop = ControlLoop(ctrl, Source(plan_at), _Sink(), log_path=tmp_path / f"{plan_at}.csv")
        loop.run(max_wall_s=5)
        sent = [(t, cmd.name, cmd.reason) for t, cmd in loop.sink.sent]
        assert sent[0][1] == "Stop" and "invalidated" in sent[0][2]
        assert loop.source.waits[1] <= ARRIVAL_POLL_S  # standing: looking for a plan
        if plan_at is None:
            assert [s for s in sent if s[1] != "Stop"] == [] and loop.controller.generation == 0
            assert all(w <= ARRIVAL_POLL_S for w in loop.source.waits[1:])
            continue
        assert sent[1][0] == 1.0 and sent[1][1] != "Stop" and loop.controller.generation == 1, sent
        assert loop.standing is None and "loop ended" in sent[-1][2]
        assert "a plan arrived during a Stop" in (tmp_path / "2.csv").read_text()


def test_a_bundle_reads_the_same_whatever_its_lzma_preset(coarse_fields, model, profile, tmp_path):
    """The station writes its leg records at LZMA preset 1 (faster), exports at 6: the same fields back."""
    from srhc_pde.core.bundle import write_bundle
    from srhc_pde.core.geometry import Pose
    from srhc_pde.core.legs import Leg

    legs = [Leg(f, Pose(), name) for name, f in coarse_fields.items()]
    back = []
    for preset in (1, 6):
        path = write_bundle(tmp_path / f"p{preset}.npz", legs, profile, model, (0.0, 0.0, 0.0), 3.0, "p", preset=preset)
        back.append(load_bundle(path).controller().legs)
    for a, c in zip(*back):
        for name in ("g", "omega_nodes", "labels"):
            assert np.array_equal(getattr(a.field, name), getattr(c.field, name), equal_nan=True)
    assert (tmp_path / "p1.npz").stat().st_size > (tmp_path / "p6.npz").stat().st_size  # the preset was used


def test_a_placement_only_station_plan_decodes_only_its_first_leg_on_arrival(bundle, monkeypatch):
    """A plan of fields the robot holds (its bundle's) is accepted with only the first leg's field
    decoded; each later leg decodes when the one before it is reached, on the controller's thread."""
    from srhc_pde.core.bundle import BundleLegs
    from srhc_pde.core.controller import SwitchingController
    from srhc_robot.station import StationLink, bundle_record_keys

    b = load_bundle(bundle)
    reads, real = [], BundleLegs._read
    monkeypatch.setattr(BundleLegs, "_read", lambda self, i: reads.append(i) or real(self, i))
    link = StationLink(f"tcp://127.0.0.1:{free_udp_port()}", b)  # nobody listens: it keeps trying, harmless
    try:
        keys = bundle_record_keys(b)
        manifest = b.manifest["legs"]
        entries = [{"id": f"S{k}", "pose": le["pose"], "key": keys[int(le["field"])], "record": None}
                   for k, le in enumerate(manifest)][1:]
        legs = link._legs({"legs": entries}, b"")
        assert reads == [int(manifest[1]["field"])] and legs.decodes_on_use
        link._legs({"legs": entries}, b"")  # the same plan again: its first field is still held
        assert len(reads) == 1
        c = SwitchingController(legs, b.profile)  # leg 0 current: the next one is prepared in the background
        deadline = time.monotonic() + 30
        while len(reads) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert c.wait_ready(30) and reads == [int(manifest[1]["field"]), int(manifest[2]["field"])]
        assert [leg.name for leg in legs] == [e["id"] for e in entries]
    finally:
        link.close()
