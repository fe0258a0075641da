"""The ground station link (issue 27): frames signed and checked, change datagrams, and the station,
srhc-robot and the simulated robot end to end over loopback with an obstacle appearing mid-run."""

import json
import socket
import subprocess
import sys
import threading
import time

import pytest
import shapely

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


def _free_port(kind=socket.SOCK_STREAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_station_robot_and_simulated_robot_over_loopback(tmp_path):
    """Separate processes: the station, srhc-robot (signed link) and the simulated robot; an obstacle
    datagram mid-run across a later leg. The robot reaches the goal without entering the obstacle,
    flying the legs the station sent."""
    from validation.simrobot import free_udp_port, simulate

    arena = tmp_path / "room.toml"
    arena.write_text('name = "room"\n[boundary]\npolygon = [[0, 0], [1200, 0], [1200, 600], [0, 600]]\n'
                     'holes = [[[500, 0], [700, 0], [700, 250], [500, 250]]]\n')
    cache, key = tmp_path / "cache", tmp_path / "key"
    key.write_bytes(KEY)
    res = ["--h", "4", "--n-theta", "16"]
    common = [str(arena), "--start", "100", "300", "0", "--goal", "1100", "300"]
    run = [sys.executable, "-m", "srhc_pde.cli"]
    subprocess.run(run + ["plan", *common, "-o", str(tmp_path / "plan"), "--runs", "10", "--cache", str(cache), *res],
                   check=True, capture_output=True)
    bundle = tmp_path / "b.npz"
    subprocess.run(run + ["export", str(tmp_path / "plan" / "mission.toml"), "-o", str(bundle), "--cache", str(cache)],
                   check=True, capture_output=True)
    port, changes = _free_port(), free_udp_port()
    station = subprocess.Popen(run + ["station", *common, "--listen", f"tcp://127.0.0.1:{port}", "--changes",
                                      f"udp://127.0.0.1:{changes}", "--key", str(key), "-o", str(tmp_path / "log"),
                                      "--cache", str(cache), "--max-wall", "150", *res],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(3.0)
    p_pose, p_cmd = free_udp_port(), free_udp_port()
    robot = subprocess.Popen([sys.executable, "-m", "srhc_robot.cli", "--bundle", str(bundle), "--pose",
                              f"udp://127.0.0.1:{p_pose}", "--commands", f"udp://127.0.0.1:{p_cmd}", "--station",
                              f"tcp://127.0.0.1:{port}", "--key", str(key), "--max-wall", "120"],
                             stderr=subprocess.PIPE, text=True)
    time.sleep(1.5)
    # across the route's last third, sent while the robot is on an early leg
    box = [[860, 260], [940, 260], [940, 380], [860, 380]]

    def obstacle():
        time.sleep(2.0)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(b"{not json", ("127.0.0.1", changes))
            s.sendto(json.dumps({"add": {"box": box}}).encode(), ("127.0.0.1", changes))

    threading.Thread(target=obstacle, daemon=True).start()
    track = []
    end = simulate(bundle, f"udp://127.0.0.1:{p_pose}", f"udp://127.0.0.1:{p_cmd}", speedup=10.0, seed=2, max_t=600,
                   patience=200, track=track)
    robot_err = robot.communicate(timeout=60)[1]
    station.terminate()
    out, err = station.communicate(timeout=60)
    log = [json.loads(line) for line in (tmp_path / "log" / "station.jsonl").read_text().splitlines()]
    kinds = [e["kind"] for e in log]
    assert "mission complete" in robot_err, robot_err + err
    assert "change" in kinds and "malformed_change" in kinds and "plan" in kinds, kinds
    assert any(e["kind"] == "hello" and e["matches_plan"] for e in log)  # the bundle is the station's first plan
    poly = shapely.Polygon(box)
    assert not any(poly.covers(shapely.Point(x, y)) for _, x, y, _ in track), "the robot entered the obstacle"
    assert abs(end["x"] - 1100) < 30 and abs(end["y"] - 300) < 30, end
    assert "refused" not in kinds and "refused_message" not in kinds, log
    import re

    plans = int(re.search(r"station link: .*?(\d+) plans", robot_err).group(1))
    sent = [e for e in log if e["kind"] == "plan"]
    assert plans == len(sent) >= 1, (robot_err, sent)  # every plan the station sent was received and used
    assert any("flying plan" in str(e.get("what")) for e in log if e["kind"] == "event"), log
    print(robot_err, out, err, sent, sep="\n")
