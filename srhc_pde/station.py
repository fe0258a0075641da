"""``srhc-pde station``: the ground station that re-plans in flight and streams new legs to the robot.

The station holds a :class:`~srhc_pde.planning.replanner.Replanner` for the arena and mirrors
the robot: ``srhc-robot --station tcp://HOST:PORT`` reports every pose it steps, and the
station steps its own re-planning controller (background re-plans) on them. When that
controller's plan changes, the station sends it (wire format: :mod:`srhc_pde.core.link`):

- a plan generation number and leg ids; a leg record (the field, checksummed) for each field
  the robot does not hold, a placement-only record for the others;
- ``switch: "now"`` for a plan from the robot's pose (it left its leg, or a change reached the
  leg it flies); ``"at_waypoint"`` for the rest of the route re-planned ahead of the robot,
  flown from the waypoint it names;
- ``invalidate`` for legs an arena change reached, at once;
- ``partial: true`` for the first new leg of a re-plan sent as soon as it is solved, the rest
  following in the next plan (the robot Stops at that leg's goal until it comes).

Arena changes arrive as UDP datagrams of JSON (``--changes udp://HOST:PORT``)::

    {"add": {"box1": [[x, y], ...]}}      # or a list of polygons (ids assigned); mm
    {"remove": ["box1"]}
    {"replace": "lab.toml"}               # an arena file (walls, mesh, or a map_server map), or a map YAML

A malformed datagram is ignored, counted and logged. The log (``-o LOGDIR``) is
``LOGDIR/station.jsonl``: one JSON object per line (``t`` wall seconds, ``kind``, details) for
every pose, event, change, message and refusal.
"""

from __future__ import annotations

import hashlib
import json
import math
import select
import socket
import tempfile
import time
from pathlib import Path

from .core.errors import ArgumentError, SrhcError
from .core.link import FrameReader, encode_frame, record_key

__all__ = ["Station", "parse_change", "address", "RECORD_PRESET", "REPLAN_POLL_S"]

#: How often (s) the station looks whether a background re-plan has finished, while one runs.
REPLAN_POLL_S = 0.02

#: LZMA preset of the leg records the station sends: encoding a default-resolution field takes about a
#: quarter of the time of the bundles' 6 (0.17 against 0.62 s for 0.71 M unknowns) for 5 % more bytes.
RECORD_PRESET = 1


def parse_change(data: bytes, base_dir: Path = Path(".")) -> dict:
    """An arena-change datagram → keyword arguments of
    :meth:`~srhc_pde.planning.replanner.Replanner.update_arena`; ValueError naming what is wrong."""
    try:
        msg = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"not UTF-8 JSON ({exc})") from None
    if not isinstance(msg, dict) or not msg or set(msg) - {"add", "remove", "replace"}:
        raise ValueError("expected an object with 'add', 'remove' and/or 'replace', got "
                         f"{sorted(msg) if isinstance(msg, dict) else type(msg).__name__}")
    out = {}
    if "add" in msg:
        add = msg["add"]
        polys = add.values() if isinstance(add, dict) else add if isinstance(add, list) else None
        if polys is None or not all(isinstance(p, list) and len(p) >= 3 and all(
                isinstance(v, list) and len(v) == 2 and all(isinstance(c, (int, float)) and math.isfinite(c) for c in v)
                for v in p) for p in polys):
            raise ValueError("'add' must map ids to polygons (lists of at least 3 [x, y] numbers, mm), or list them")
        out["add"] = {str(k): v for k, v in add.items()} if isinstance(add, dict) else list(add)
    if "remove" in msg:
        if not isinstance(msg["remove"], list):
            raise ValueError("'remove' must be a list of obstacle ids")
        out["remove"] = [str(k) for k in msg["remove"]]
    if "replace" in msg:
        from .planning.arena import Arena, load_arena, read_map_server

        path = base_dir / str(msg["replace"])
        if path.suffix in (".yaml", ".yml"):
            free, occupied = read_map_server(path)
            out["replace"] = Arena(path.stem, free, str(path), occupied)
        else:
            out["replace"] = load_arena(path)
    return out


class Station:
    """The ground station (see the module docstring).

    Parameters
    ----------
    replanner : Replanner
    start : (x, y, θ)
        The pose the robot's bundle was planned from (mm, mm, rad).
    listen : (host, port)
    changes : (host, port), optional
        Where arena-change datagrams arrive.
    key : bytes, optional
        The link's shared key (every message signed and checked).
    log_dir : path, optional
    foxglove : int, optional
        Also serve the live view on this port (Foxglove WebSocket, loopback;
        :class:`~srhc_pde.live.LiveView`, the ``viz`` extra): the arena as it is now, the
        current plan, the robot's reported poses with the station's command for them, and the
        station's records as events.
    """

    def __init__(self, replanner, start, listen, changes=None, key=None, log_dir=None, say=None,
                 foxglove: int | None = None):
        self.view = None  # set last: no server is left running when the set-up above fails
        self.r, self.start, self.key = replanner, tuple(start), key
        self.say = say or (lambda m: None)
        self.ctrl = replanner.controller(self.start, blocking=False)
        self.server = socket.create_server(listen)
        self.address = self.server.getsockname()[:2]
        self.udp = None
        if changes is not None:
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind(changes)
        self.log = None
        if log_dir is not None:
            Path(log_dir).mkdir(parents=True, exist_ok=True)
            self.log = open(Path(log_dir) / "station.jsonl", "a", buffering=1)
        self.counts = {"poses": 0, "plans_sent": 0, "records_sent": 0, "placements_sent": 0, "acks": 0,
                       "refused_acks": 0, "changes": 0, "malformed_changes": 0, "refused_messages": 0}
        self._ids: dict[int, str] = {}
        self._n = 0
        self._seq = 0
        self._reset_robot()
        if foxglove is not None:
            from .live import LiveView

            self.view = LiveView(foxglove, name="srhc-pde station")
            self._show_plan()

    def _reset_robot(self) -> None:
        self.robot_keys: set[str] = set()
        self.generation = 0
        self._sent = None  # the plan (object identities) the robot flies or was sent
        self._sent_upcoming = None
        self._sent_invalid: set[str] = set()
        self._last_pose = None  # (x, y, θ, t) the robot last reported

    # -- bookkeeping ------------------------------------------------------------------------------
    def _record(self, kind: str, **fields) -> None:
        if self.log is not None:
            self.log.write(json.dumps({"t": time.time(), "kind": kind, **fields}, default=str) + "\n")
        if self.view is not None and kind != "pose":
            self.view.event("station", kind, {k: v for k, v in fields.items() if k != "outlines"})
            if kind in ("plan", "change", "hello"):
                self._show_plan()

    def _show_plan(self) -> None:
        """The live view's scene: the arena as it is now and the station's current plan."""
        true, _ = self.r.free()
        self.view.show_plan([p.leg for p in self.ctrl.legs], arena_free=true)

    def _id(self, placed) -> str:
        key = id(placed)
        if key not in self._ids:
            self._ids[key] = f"S{self._n}"
            self._n += 1
        return self._ids[key]

    @staticmethod
    def _key(field) -> str:
        policy = None if field.policy is None else hashlib.sha256(field.policy.tobytes()).hexdigest()[:20]
        return record_key(field.domain.digest(), field.grid.describe(), field.meta.get("model"), policy)

    def _frame(self, header: dict, payload: bytes = b"") -> bytes:
        self._seq += 1
        return encode_frame({**header, "seq": self._seq}, payload, self.key)

    # -- messages to the robot --------------------------------------------------------------------
    def _send_plan(self, sock, legs: list, switch: str, after: str | None = None, partial: bool = False) -> None:
        from .core.bundle import write_bundle
        from .core.geometry import Pose
        from .core.legs import Leg

        entries, new, index = [], [], {}
        for p in legs:
            f = p.leg.field
            key = self._key(f)
            rec = None
            if key not in self.robot_keys:
                if key not in index:
                    index[key] = len(new)
                    new.append(f)
                rec = index[key]
            entries.append({"id": self._id(p), "pose": [p.leg.pose.x, p.leg.pose.y, p.leg.pose.phi], "key": key,
                            "record": rec})
        payload = b""
        if new:
            with tempfile.TemporaryDirectory(prefix="srhc-station-") as tmp:
                path = Path(tmp) / "records.npz"
                write_bundle(path, [Leg(f, Pose(), "") for f in new], self.r.profile, self.r.model, self.start,
                             3.0, "records", preset=RECORD_PRESET)
                payload = path.read_bytes()
        self.generation += 1
        invalid = sorted(self._invalid_ids())
        sock.sendall(self._frame({"type": "plan", "generation": self.generation, "legs": entries, "switch": switch,
                                  "after": after, "invalidate": invalid, "partial": partial}, payload))
        self.robot_keys |= set(index)
        self._sent_invalid |= set(invalid)
        self.counts["plans_sent"] += 1
        self.counts["records_sent"] += len(new)
        self.counts["placements_sent"] += len(entries) - len(new)
        self._record("plan", seq=self._seq, generation=self.generation, switch=switch, after=after, partial=partial,
                     legs=[e["id"] for e in entries],
                     records=len(new), bytes=len(payload), outlines=_outlines(legs, entries))
        self.say(f"plan {self.generation} ({switch}{' after ' + after if after else ''}): {len(entries)} legs, "
                 f"{len(new)} new records ({len(payload) / 1e6:.1f} MB)")

    def _invalid_ids(self) -> set[str]:
        return {self._id(self.ctrl.legs[k]) for k in self.ctrl.invalidated}

    # -- messages from the robot ------------------------------------------------------------------
    def _hello(self, sock, head: dict) -> None:
        self._reset_robot()
        self.robot_keys = {str(k) for k in head.get("keys", [])}
        legs = self.ctrl.legs
        robot_ids, robot_keys = head.get("legs", []), head.get("leg_keys", [])
        if robot_keys == [self._key(p.leg.field) for p in legs] and len(robot_ids) == len(legs):
            for p, rid in zip(legs, robot_ids):  # the robot's bundle is this plan: its ids name the legs
                self._ids[id(p)] = str(rid)
            self._sent = [id(p) for p in legs]
            self._record("hello", mission=head.get("mission"), matches_plan=True)
        else:
            self._record("hello", mission=head.get("mission"), matches_plan=False)
            self._send_plan(sock, legs[self.ctrl.leg:], "now")
            self._sent = [id(p) for p in legs]
        self.say(f"robot connected: bundle {head.get('mission')!r}, {len(robot_ids)} legs")

    def _pose(self, sock, head: dict) -> None:
        self.counts["poses"] += 1
        x, y, th, t = (float(head[k]) for k in ("x", "y", "theta", "t"))
        self._record("pose", x=x, y=y, theta=th, pose_t=t, leg=head.get("leg"), generation=head.get("generation"))
        self._last_pose = (x, y, th, t)
        cmd = self.ctrl.step(x, y, th, t)
        if self.view is not None:
            self.view.step(x, y, th, cmd)
        self._sync(sock)

    def _restep(self, sock) -> None:
        """Step the mirror again at the robot's last pose and send what that changes: after an arena
        change (so that it invalidates and re-plans at once) and when a background re-plan has a
        result, instead of at the robot's next pose (up to 1/3 s at 3 Hz, twice)."""
        if self._last_pose is not None:
            self.ctrl.step(*self._last_pose)
        self._sync(sock)

    def _sync(self, sock) -> None:
        """Send what changed in the station's plan: invalidations, a new plan, an upcoming rest."""
        ctrl = self.ctrl
        invalid = self._invalid_ids() - self._sent_invalid
        if invalid:
            sock.sendall(self._frame({"type": "invalidate", "generation": self.generation, "ids": sorted(invalid)}))
            self._sent_invalid |= invalid
            self._record("invalidate", ids=sorted(invalid))
        if [id(p) for p in ctrl.legs] != self._sent:
            if self._sent_upcoming is not None and [id(p) for p in ctrl.legs] == self._sent_upcoming:
                self._sent = self._sent_upcoming  # the robot switched to it at the waypoint too
            else:
                self._send_plan(sock, ctrl.legs[ctrl.leg:], "now", partial=ctrl.partial)
                self._sent = [id(p) for p in ctrl.legs]
            self._sent_upcoming = None
        up = ctrl.upcoming
        if up is not None and [id(p) for p in up[1]] != self._sent_upcoming:
            i, legs = up
            self._send_plan(sock, legs, "at_waypoint", after=self._id(ctrl.legs[i]))
            self._sent_upcoming = [id(p) for p in legs]

    def _message(self, sock, head: dict) -> None:
        kind = head["type"]
        if kind == "hello":
            self._hello(sock, head)
        elif kind == "pose":
            self._pose(sock, head)
        elif kind == "event":
            self._record("event", what=head.get("what"), pose_t=head.get("t"), robot_wall=head.get("wall"))
        elif kind == "ack":
            self.counts["acks" if head.get("ok") else "refused_acks"] += 1
            if head.get("ok"):
                self._record("ack", ack=head.get("ack"))
            else:
                self._record("refused", ack=head.get("ack"), error=head.get("error"))
                self.say(f"the robot refused message {head.get('ack')}: {head.get('error')}")

    def _change(self, data: bytes) -> None:
        try:
            kwargs = parse_change(data)
            ids = self.r.update_arena(**kwargs)
        except (ValueError, SrhcError) as exc:
            self.counts["malformed_changes"] += 1
            self._record("malformed_change", error=str(exc), data=data[:200].decode("utf-8", "replace"))
            self.say(f"arena change ignored: {exc}")
            return
        self.counts["changes"] += 1
        self._record("change", added=ids, removed=kwargs.get("remove", []), replaced="replace" in kwargs)
        self.say(f"arena changed (version {self.r.version}): added {ids or 'none'}, removed "
                 f"{kwargs.get('remove') or 'none'}{', replaced' if 'replace' in kwargs else ''}")

    # -- the loop ---------------------------------------------------------------------------------
    def run(self, max_wall_s: float | None = None) -> str:
        """Serve until the robot reports the final goal, ``max_wall_s`` passes, or SIGINT."""
        start = time.monotonic()
        robot, reader = None, None
        try:
            while max_wall_s is None or time.monotonic() - start < max_wall_s:
                watch = [self.server] + ([self.udp] if self.udp else []) + ([robot] if robot else [])
                ready, _, _ = select.select(watch, [], [], REPLAN_POLL_S if self.ctrl.replanning else 0.2)
                if self.udp in ready:
                    self._change(self.udp.recv(65536))
                    if robot is not None:
                        self._restep(robot)
                if robot is not None and self.ctrl.replan_ready:
                    self._restep(robot)
                if self.server in ready:
                    conn, peer = self.server.accept()
                    if robot is not None:
                        robot.close()
                    robot, reader = conn, FrameReader(self.key)
                    self._record("connected", peer=str(peer))
                if robot is not None and robot in ready:
                    data = robot.recv(1 << 20)
                    if not data:
                        self._record("disconnected")
                        self.say("robot disconnected")
                        robot.close()
                        robot = None
                        continue
                    before = sum(reader.refused.values())
                    for head, _ in reader.feed(data):
                        self._message(robot, head)
                    if sum(reader.refused.values()) > before:
                        self.counts["refused_messages"] += sum(reader.refused.values()) - before
                        self._record("refused_message", error=reader.last_error)
                        self.say(f"robot message refused: {reader.last_error}")
                    if reader.broken:
                        robot.close()
                        robot = None
                if self.ctrl.done:
                    return "the robot reached the goal"
            return "time limit"
        except KeyboardInterrupt:
            return "interrupted"
        finally:
            if robot is not None:
                robot.close()
            self.server.close()
            if self.udp is not None:
                self.udp.close()
            self._record("end", counts=self.counts, replanner=dict(self.r.counts))
            if self.log is not None:
                self.log.close()
            if self.view is not None:
                self.view.close()


def _outlines(legs, entries) -> dict:
    """Each sent leg's domain outline and goal disc in the world (mm, to 0.1 mm), by leg id: what
    ``srhc-pde log2mcap`` draws for legs replaced in flight."""
    out = {}
    for p, e in zip(legs, entries):
        gx, gy = p.leg.goal_world()
        rings = [p.leg.pose.points_to_world(loop).round(1).tolist() for loop in p.leg.field.domain.region.loops]
        out[e["id"]] = {"rings": rings, "goal": [round(gx, 1), round(gy, 1), p.leg.field.domain.goal.radius]}
    return out


def address(url: str, scheme: str) -> tuple[str, int]:
    """``scheme://HOST:PORT`` → (host, port); ArgumentError naming the option otherwise."""
    from urllib.parse import urlsplit

    parts = urlsplit(url)
    try:
        port = parts.port
    except ValueError:
        port = None
    if parts.scheme != scheme or not parts.hostname or port is None:
        raise ArgumentError(f"expected {scheme}://HOST:PORT, got {url!r}")
    return parts.hostname, port
