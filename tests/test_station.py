"""The ground station link (issue 27): frames signed and checked, change datagrams, and the station,
srhc-robot and the simulated robot end to end over loopback with an obstacle appearing mid-run."""

import pytest

from srhc_pde.core.link import FrameReader, LinkError, encode_frame, read_key
from srhc_pde.station import parse_change

KEY = b"0123456789abcdef-test-key"


def test_frames_are_signed_and_unsigned_wrong_or_replayed_ones_refused():
    reader = FrameReader(KEY)
    good = [encode_frame({"type": "pose", "seq": k, "x": 1.0}, b"", KEY) for k in (1, 2)]
    plan = encode_frame({"type": "plan", "seq": 3}, b"\x00payload" * 1000, KEY)
    stream = good[0] + good[1][:7]
    got = reader.feed(stream)  # one whole frame, one cut in the middle
    assert [h["seq"] for h, _ in got] == [1]
    got = reader.feed(good[1][7:] + plan)
    assert [h["seq"] for h, _ in got] == [2, 3] and got[1][1] == b"\x00payload" * 1000
    unsigned = encode_frame({"type": "plan", "seq": 4}, b"x")
    forged = bytearray(encode_frame({"type": "plan", "seq": 5}, b"legs", KEY))
    forged[-33] ^= 1  # a payload byte changed after signing
    wrong_key = encode_frame({"type": "plan", "seq": 6}, b"", b"another key, 16 bytes or more")
    replay = good[1]
    assert reader.feed(unsigned + bytes(forged) + wrong_key + replay) == []
    assert reader.refused == {"malformed": 0, "unsigned": 1, "bad_signature": 2, "replayed": 1}
    assert "replay" in reader.last_error
    assert [h["seq"] for h, _ in reader.feed(encode_frame({"type": "pose", "seq": 7}, b"", KEY))] == [7]
    # without a key, frames are read as they come; garbage breaks the stream (the connection is dropped)
    plain = FrameReader()
    assert len(plain.feed(encode_frame({"type": "pose", "seq": 1}))) == 1
    plain.feed(b"GET / HTTP/1.1\r\n\r\n")
    assert plain.broken and plain.refused["malformed"] == 1


def test_link_key_file(tmp_path):
    (tmp_path / "k").write_bytes(b"  " + KEY + b"\n")
    assert read_key(tmp_path / "k") == KEY
    (tmp_path / "short").write_text("abc")
    with pytest.raises(LinkError, match="at least 16 bytes"):
        read_key(tmp_path / "short")
    with pytest.raises(LinkError, match="cannot read the link key"):
        read_key(tmp_path / "missing")


def test_change_datagrams(tmp_path):
    assert parse_change(b'{"add": {"box": [[0, 0], [10, 0], [10, 10]]}}') == {"add": {"box": [[0, 0], [10, 0], [10, 10]]}}
    assert parse_change(b'{"remove": ["box"]}') == {"remove": ["box"]}
    for bad, needle in ((b"\xff", "UTF-8 JSON"), (b"[1, 2]", "expected an object"), (b'{"move": 1}', "expected"),
                        (b'{"add": {"box": [[0, 0], [10, 0]]}}', "at least 3"), (b'{"add": [[[0, "a"], [1, 1], [2, 0]]]}', "numbers"),
                        (b'{"remove": "box"}', "list of obstacle ids")):
        with pytest.raises(ValueError, match=needle):
            parse_change(bad)
    (tmp_path / "a.toml").write_text('name = "a"\n[boundary]\npolygon = [[0, 0], [100, 0], [100, 100], [0, 100]]\n')
    assert parse_change(b'{"replace": "a.toml"}', tmp_path)["replace"].name == "a"


def test_station_robot_and_simulated_robot_over_loopback(tmp_path):
    """Separate processes: the station, srhc-robot (signed link) and the simulated robot; an obstacle
    datagram mid-run across a later leg (after a malformed one). The robot reaches the goal without
    entering the obstacle, flying the plans the station sent (validation/stationloop.py)."""
    from validation.stationloop import run

    doc = run(tmp_path, foxglove=True)
    report = {k: v for k, v in doc.items() if not k.endswith(("stderr", "stdout"))}
    assert doc["complete"] and doc["poses_in_obstacle"] == 0, (report, doc["robot_stderr"], doc["station_stderr"])
    assert doc["hello_matches_plan"]  # the bundle is the station's first plan: no records resent
    assert doc["plans_sent"] >= 1 and doc["plans_received"] == doc["plans_sent"] and doc["plans_flown"] >= 1, report
    assert doc["changes"] == 1 and doc["malformed_changes"] == 1 and doc["refused"] == 0, report
    assert doc["station_logged_its_end"], report
    assert doc["passed"], report
    # the station's live view showed the arena, the plan, the robot's poses with commands, and the change
    live = doc["live"]
    assert live.get("/arena", 0) >= 1 and live.get("/legs", 0) >= 2, report  # the first plan, and after the change
    assert live.get("/robot/pose", 0) >= 10 and live["/robot/pose"] == live.get("/robot/command"), report
    assert "change" in live["events"] and "plan" in live["events"], report


@pytest.mark.slow
def test_station_with_the_room_horizon_over_loopback(tmp_path):
    """As above with ``srhc-pde station --horizon room``: the station's first plan is the room leg, not
    the robot's bundle, and the obstacle's datagram re-plans the room while the robot stands; it
    reaches the goal flying the station's legs without entering the obstacle."""
    from validation.stationloop import run

    doc = run(tmp_path, horizon="room")
    report = {k: v for k, v in doc.items() if not k.endswith(("stderr", "stdout"))}
    assert not doc["hello_matches_plan"] and doc["plans_sent"] >= 2 and doc["plans_flown"] >= 2, report
    assert doc["poses_in_obstacle"] == 0 and doc["passed"], (report, doc["robot_stderr"], doc["station_stderr"])


def test_station_sends_a_replan_without_waiting_for_the_next_pose_and_placements_for_held_fields(tmp_path):
    """In process, a robot that reports one pose and then falls silent: a box added across a later leg
    is re-planned and sent (new records, switch at a waypoint) with no further pose; removing it gives
    back the first plan's rest, sent as placement-only records (the robot holds those fields)."""
    robot = _SilentRobot(tmp_path, resolution=(4.0, 16))
    robot.send("hello", mission="m", legs=[], leg_keys=[], keys=[])  # holds nothing: the whole plan is sent
    first, payload = robot.message("plan")
    assert first["switch"] == "now" and all(e["record"] is not None for e in first["legs"]) and payload
    robot.send("pose", t=0.0, x=100.0, y=300.0, theta=0.0, leg=first["legs"][0]["id"], generation=1)
    robot.change({"add": {"box": robot.box}})
    detour, payload = robot.message("plan")  # no pose sent since
    assert detour["switch"] == "at_waypoint" and detour["after"] == first["legs"][0]["id"]
    assert payload and any(e["record"] is not None for e in detour["legs"])
    robot.change({"remove": ["box"]})
    back, payload = robot.message("plan")
    assert back["switch"] == "at_waypoint" and payload == b"" and all(e["record"] is None for e in back["legs"])
    assert [e["key"] for e in back["legs"]] == [e["key"] for e in first["legs"][1:]]
    robot.close()


def test_station_with_the_room_horizon_sends_the_room_leg_and_its_policy_and_replans_it_on_a_change(tmp_path):
    """``horizon="room"`` (``srhc-pde station --horizon room``): the robot's bundle is not the
    station's plan, so the room leg goes at once, as a record carrying its best policy under a key
    of its own (a plain field of the same domain and grid has another); an obstacle added in the
    room reaches the leg the robot flies: invalidated, and a new room leg sent at once."""
    import numpy as np

    from srhc_pde.core.bundle import load_bundle
    from srhc_pde.core.link import record_key
    from srhc_robot.station import bundle_record_keys

    robot = _SilentRobot(tmp_path, resolution=(8.0, 16), horizon="room")
    robot.send("hello", mission="m", legs=[], leg_keys=[], keys=[])
    first, payload = robot.message("plan")
    assert first["switch"] == "now" and len(first["legs"]) == 1 and first["legs"][0]["record"] == 0
    (tmp_path / "rec.npz").write_bytes(payload)
    records = load_bundle(tmp_path / "rec.npz")
    field = records.legs.field_of(0)
    assert field.policy is not None
    assert np.array_equal(field.policy, robot.station.ctrl.legs[0].leg.field.policy)
    plain = record_key(field.domain.digest(), field.grid.describe(), field.meta.get("model"))
    assert first["legs"][0]["key"] != plain != bundle_record_keys(records)[0]
    robot.send("pose", t=0.0, x=100.0, y=300.0, theta=0.0, leg=first["legs"][0]["id"], generation=1)
    robot.change({"add": {"box": robot.box}})
    invalid, _ = robot.message("invalidate")
    assert invalid["ids"] == [first["legs"][0]["id"]]
    second, payload = robot.message("plan")
    assert second["switch"] == "now" and second["legs"][0]["record"] == 0 and payload
    assert second["legs"][0]["key"] != first["legs"][0]["key"]
    robot.close()


class _SilentRobot:
    """In process: a Station on validation/stationloop's room (its thread), and a robot's end of the
    signed link that sends what it is told (no poses of its own) and arena-change datagrams."""

    def __init__(self, tmp_path, **replanner):
        import socket
        import threading

        import srhc_pde
        from srhc_pde.planning.arena import load_arena
        from srhc_pde.station import Station
        from validation.stationloop import ARENA, BOX

        (tmp_path / "room.toml").write_text(ARENA)
        self.box = BOX
        r = srhc_pde.Replanner(load_arena(tmp_path / "room.toml"), (1100, 300), cache_dir=tmp_path / "cache",
                               **replanner)
        self.station = Station(r, (100.0, 300.0, 0.0), ("127.0.0.1", 0), changes=("127.0.0.1", 0), key=KEY)
        self._changes = self.station.udp.getsockname()
        threading.Thread(target=self.station.run, kwargs={"max_wall_s": 120}, daemon=True).start()
        self.sock = socket.create_connection(self.station.address, timeout=60)
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._reader, self._seq = FrameReader(KEY), iter(range(1, 100))

    def send(self, kind, **fields):
        self.sock.sendall(encode_frame({"type": kind, "seq": next(self._seq), **fields}, b"", KEY))

    def change(self, msg: dict):
        import json

        self.udp.sendto(json.dumps(msg).encode(), self._changes)

    def message(self, kind):
        """The next message of ``kind`` (a plan acknowledged, as a robot does); others skipped."""
        while True:
            for head, payload in self._reader.feed(self.sock.recv(1 << 20)):
                if head["type"] == kind:
                    if kind == "plan":
                        self.send("ack", ack=head["seq"], ok=True, error="")
                    return head, payload

    def close(self):
        self.sock.close()
        self.udp.close()
