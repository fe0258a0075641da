"""The robot's side of the ground station link (``srhc-robot --station tcp://HOST:PORT``).

:class:`StationLink` keeps a TCP connection to ``srhc-pde station`` on background threads
(connecting again every second while there is none): it sends what the controller reports and
decodes the station's leg records (each checked against its checksum) off the control thread.
:class:`LinkedController` flies the bundle's plan and then the plans the station sends:

- a plan whose ``switch`` is ``now``, or one that invalidates the current leg, is flown at once
  (at its arrival when the robot stands at a Stop: :meth:`LinkedController.plan_ready`);
  one ``at_waypoint`` when the robot reaches the goal of the leg it names; a ``partial`` plan's
  last goal is not the final goal: the robot Stops there until the station's next plan;
- a leg the station invalidated is not flown: Stop while the robot has no valid leg;
- a lost link never stops a valid leg: the robot flies its valid legs, then stops at the end
  of the last one;
- a record that fails its checksum is refused, logged and acknowledged as refused.

numpy, the standard library and :mod:`srhc_pde.core` only (the wire format is
:mod:`srhc_pde.core.link`).
"""

from __future__ import annotations

import math
import queue
import socket
import tempfile
import threading
import time
from pathlib import Path

from srhc_pde.core.bundle import BundleError, load_bundle
from srhc_pde.core.controller import SwitchingController
from srhc_pde.core.errors import SrhcError
from srhc_pde.core.geometry import Pose
from srhc_pde.core.link import FrameReader, LinkError, encode_frame, record_key

from .transports import TransportError, udp_address

__all__ = ["StationLink", "LinkedController", "bundle_record_keys", "BUNDLE_FIELDS_KEPT"]

#: Decoded bundle fields kept with a station link (a bundle alone keeps 1): the current leg's, the
#: next leg's and a station plan's first leg, so that a placement-only plan of bundle legs rarely
#: waits for a decode (0.14 s for a default-resolution leg of the stationloop room; about 10 MB each).
BUNDLE_FIELDS_KEPT = 3


def bundle_record_keys(bundle) -> list[str]:
    """The record key of each of a bundle's fields (:func:`~srhc_pde.core.link.record_key`)."""
    return [record_key(f["domain"]["digest"], f["grid"], f.get("model"),
                       f["digests"][f"field{i}_policy"] if f.get("policy") else None)
            for i, f in enumerate(bundle.manifest["fields"])]


class StationLink:
    """A TCP connection to the ground station, on background threads (see the module docstring).

    ``inbox`` receives ``("plan", header, legs)`` (the first leg's field ready, a later leg's decoded
    on the controller's background thread when the one before it is reached) and ``("invalidate",
    ids)``; ``counts`` counts frames, refusals and reconnections; ``log`` (a callable) gets one line
    per refused message or record.
    """

    def __init__(self, url: str, bundle, key: bytes | None = None, log=None):
        if not url.startswith("tcp://"):
            raise TransportError(f"--station: expected tcp://HOST:PORT, got {url!r}")
        self.address = udp_address("udp://" + url[len("tcp://"):])
        self.bundle, self.key, self.log = bundle, key, log or (lambda line: None)
        self.inbox: queue.Queue = queue.Queue()
        self._out: queue.Queue = queue.Queue(maxsize=1000)
        self.counts = {"connections": 0, "sent": 0, "received": 0, "plans": 0, "refused_records": 0,
                       "refused_messages": 0, "dropped_reports": 0}
        # the fields the robot holds, by record key: the bundle's (decoded when first used) and received ones
        keys = bundle_record_keys(bundle)
        bundle.legs.keep = max(bundle.legs.keep, BUNDLE_FIELDS_KEPT)
        self._fields = {k: (lambda i=i: bundle.legs.field_of(self._leg_of_field(i))) for i, k in enumerate(keys)}
        self._seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="srhc-station-link")
        self._thread.start()

    def _leg_of_field(self, i: int) -> int:
        return next(k for k, le in enumerate(self.bundle.manifest["legs"]) if int(le["field"]) == i)

    # -- sending (never blocks the caller) --------------------------------------------------------
    def send(self, kind: str, **fields) -> None:
        try:
            self._out.put_nowait((kind, fields))
        except queue.Full:
            self.counts["dropped_reports"] += 1

    def _frame(self, kind: str, fields: dict) -> bytes:
        self._seq += 1
        return encode_frame({"type": kind, "seq": self._seq, **fields}, b"", self.key)

    # -- the connection -----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                sock = socket.create_connection(self.address, timeout=1.0)
            except OSError:
                time.sleep(1.0)
                continue
            self.counts["connections"] += 1
            self._seq = 0  # a new connection: the station's replay window starts again too
            try:
                self._serve(sock)
            except OSError as exc:
                self.log(f"station link lost: {exc}")
            finally:
                sock.close()

    def _serve(self, sock) -> None:
        sock.settimeout(0.05)
        reader = FrameReader(self.key)
        ids = [le.get("name") or f"L{k}" for k, le in enumerate(self.bundle.manifest["legs"])]
        keys = bundle_record_keys(self.bundle)
        while not self._out.empty():  # reports from before this connection are stale
            self._out.get_nowait()
        sock.sendall(self._frame("hello", {"mission": self.bundle.manifest.get("mission"), "legs": ids,
                                           "leg_keys": [keys[int(le["field"])] for le in self.bundle.manifest["legs"]],
                                           "keys": sorted(self._fields)}))
        while not self._stop.is_set():
            try:
                while True:
                    kind, fields = self._out.get_nowait()
                    sock.sendall(self._frame(kind, fields))
                    self.counts["sent"] += 1
            except queue.Empty:
                pass
            try:
                data = sock.recv(1 << 20)
            except socket.timeout:
                continue
            if not data:
                raise OSError("the station closed the connection")
            before = sum(reader.refused.values())
            for head, payload in reader.feed(data):
                self.counts["received"] += 1
                self._handle(sock, head, payload)
            if sum(reader.refused.values()) > before:
                self.counts["refused_messages"] += sum(reader.refused.values()) - before
                self.log(f"station message refused: {reader.last_error}")
            if reader.broken:
                raise OSError(f"station link broken: {reader.last_error}")

    def _ack(self, sock, seq: int, ok: bool, error: str = "") -> None:
        sock.sendall(self._frame("ack", {"ack": seq, "ok": ok, "error": error}))

    def _handle(self, sock, head: dict, payload: bytes) -> None:
        kind = head["type"]
        try:
            if kind == "invalidate":
                self.inbox.put(("invalidate", [str(i) for i in head["ids"]]))
            elif kind == "plan":
                self.inbox.put(("plan", head, self._legs(head, payload)))
                self.counts["plans"] += 1
            else:
                raise LinkError(f"unknown message type {kind!r}")
        except (SrhcError, KeyError, TypeError, ValueError) as exc:
            self.counts["refused_records"] += 1
            self.log(f"station {kind} (seq {head['seq']}) refused: {exc}")
            self._ack(sock, head["seq"], False, str(exc))
            return
        self._ack(sock, head["seq"], True)

    def _legs(self, head: dict, payload: bytes) -> "_LinkLegs":
        """The plan's legs, their new records checked and decoded here (off the control thread), and
        the first leg's field ready."""
        received = None
        if payload:
            with tempfile.TemporaryDirectory(prefix="srhc-link-") as tmp:
                path = Path(tmp) / "records.npz"
                path.write_bytes(payload)
                try:
                    b = load_bundle(path)
                    b.verify()  # every record against its checksum, before any is used
                    received = [b.legs.field_of(i) for i in range(len(b.legs))]
                except BundleError as exc:
                    raise LinkError(f"a leg record failed its check: {exc}") from None
        legs = []
        for entry in head["legs"]:
            key, rec = str(entry["key"]), entry.get("record")
            if rec is not None:
                if received is None or not 0 <= int(rec) < len(received):
                    raise LinkError(f"leg {entry['id']!r} names record {rec}, not in the message")
                field = received[int(rec)]
                self._fields[key] = (lambda f=field: f)
            elif key not in self._fields:
                raise LinkError(f"leg {entry['id']!r} is placement-only for a field this robot does not hold")
            x, y, phi = (float(v) for v in entry["pose"])
            legs.append(_LinkLeg(self._fields[key], Pose(x, y, phi), str(entry["id"])))
        if not legs:
            raise LinkError("a plan without legs")
        legs[0].hold()  # the leg flown at the switch is decoded here; the others when the one before is reached
        return _LinkLegs(legs)

    def close(self) -> None:
        self._stop.set()


class _LinkLeg:
    """A leg of a station plan: its field is taken from where the robot holds it when first asked for
    (a bundle's field is decoded then; a received record's was decoded on arrival)."""

    def __init__(self, load, pose: Pose, name: str):
        self._load, self.pose, self.name = load, pose, name
        self._field = None

    def hold(self) -> None:
        """Decode the field now and keep it (the plan's first leg: the switch must not wait for it)."""
        self._field = self._load()

    @property
    def field(self):
        return self._field if self._field is not None else self._load()


class _LinkLegs(list):
    """A station plan's legs: :class:`~srhc_pde.core.controller.SwitchingController` prepares each
    next leg on a background thread (``decodes_on_use``), so that no control step waits for a decode."""

    decodes_on_use = True


class LinkedController:
    """A controller flying the bundle's plan, then the station's (see the module docstring); the
    interface :class:`~srhc_robot.loop.ControlLoop` uses (``step``, ``stop_command``, ``done``,
    ``leg``, ``last_t``, ``restart_clock``)."""

    def __init__(self, bundle, link: StationLink):
        self.link, self.profile = link, bundle.profile
        self.ids = [le.get("name") or f"L{k}" for k, le in enumerate(bundle.manifest["legs"])]
        self.inner = bundle.controller()
        self.generation = 0
        self.invalid: set[str] = set()
        self.pending = None  # (header, legs) of a plan waiting for its switch
        self.partial = False  # the plan flown is the start of a re-plan: more legs follow
        self._last_reason = None
        self._last_leg = None

    # -- the ControlLoop interface ---------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.inner.done and not self.partial

    @property
    def leg(self) -> int:
        return self.inner.leg

    @property
    def last_t(self) -> float:
        return self.inner.last_t

    def restart_clock(self) -> None:
        self.inner.restart_clock()

    def stop_command(self, reason: str, omega: float = math.nan, done: bool = False):
        return self.inner.stop_command(reason, omega, done)

    # -- flying -----------------------------------------------------------------------------------
    def _swap(self, head: dict, legs: list, t: float) -> None:
        last_t = self.inner.last_t
        self.inner = SwitchingController(legs, self.profile)
        self.inner.last_t = last_t
        self.ids = [leg.name for leg in legs]
        self.generation = int(head["generation"])
        self.partial = bool(head.get("partial"))
        self.pending = None
        self.link.send("event", t=t, what=f"flying plan {self.generation} from leg {self.ids[0]}", wall=time.time())

    def _receive(self) -> None:
        """Take what the link decoded: invalidations, and the newest plan as the pending one."""
        while True:
            try:
                msg = self.link.inbox.get_nowait()
            except queue.Empty:
                return
            if msg[0] == "invalidate":
                self.invalid |= set(msg[1])
            else:
                _, head, legs = msg
                self.invalid |= {str(i) for i in head.get("invalidate", [])}
                self.pending = (head, legs)

    def _flies_now(self) -> bool:
        return self.pending is not None and (self.pending[0].get("switch") == "now" or self.ids[self.leg] in self.invalid)

    def plan_ready(self) -> bool:
        """Whether a plan has arrived that the next step flies at once (``switch`` now, or the current
        leg invalidated). :class:`~srhc_robot.loop.ControlLoop` asks while the robot stands at a Stop,
        and then steps its last pose again without waiting for the next one."""
        self._receive()
        return self._flies_now()

    def step(self, x: float, y: float, theta: float, t: float):
        self._receive()
        tt = float(t) if isinstance(t, (int, float)) else math.nan
        if self._flies_now():
            self._swap(*self.pending, tt)
        if self.ids[self.leg] in self.invalid:
            cmd = self.inner.stop_command(f"leg {self.ids[self.leg]} was invalidated: waiting for the station's plan")
        else:
            before = self.leg
            cmd = self.inner.step(x, y, theta, t)
            if (self.pending is not None and cmd.leg > before and not cmd.done
                    and self.pending[0].get("after") == self.ids[before]):
                self._swap(*self.pending, tt)  # the waypoint the new plan starts from: switch now
                cmd = self.inner.step(x, y, theta, t)
            if cmd.done and self.partial:  # the last leg of a partial plan: its followers are on their way
                cmd = self.inner.stop_command("waiting for the rest of the station's re-planned route")
        self._report(x, y, theta, tt, cmd)
        return cmd

    def _report(self, x, y, theta, t, cmd) -> None:
        try:
            pose = [float(x), float(y), float(theta)]
        except (TypeError, ValueError):
            pose = [math.nan] * 3
        if all(math.isfinite(v) for v in pose) and math.isfinite(t):
            self.link.send("pose", t=t, x=pose[0], y=pose[1], theta=pose[2], leg=self.ids[self.leg],
                           generation=self.generation)
        if cmd.leg != self._last_leg:
            if self._last_leg is not None:
                self.link.send("event", t=t, what=f"switched to leg {self.ids[self.leg]}")
            self._last_leg = cmd.leg
        if cmd.reason != self._last_reason:
            if cmd.reason:
                self.link.send("event", t=t, what=f"Stop: {cmd.reason}")
            self._last_reason = cmd.reason
