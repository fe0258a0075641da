"""Pose sources and command sinks, chosen by URL.

Pose sources (``--pose``):
``udp://HOST:PORT``  bind and receive datagrams; each is one ASCII line ``t,x,y,theta``
                     (s, mm, mm, rad). Bind to 127.0.0.1 unless told otherwise.
``stdin``            the same lines on standard input.
``replay:FILE``      the lines of a log file (``t,x,y,theta``, a header line allowed), paced by
                     their time stamps (``replay:FILE?speed=10`` ten times faster, ``speed=0``
                     as fast as possible).
``mocap:KIND://HOST?body=NAME``
                     a motion-capture system through the ``motioncapture`` library (the optional
                     ``mocap`` extra): KIND is vicon, optitrack, qualisys, vrpn, … (``mocap:mock?
                     body=NAME&rigid_bodies=NAME(x,y,z,qw,qx,qy,qz)`` its simulated backend). Metres
                     become mm, the heading is the body x axis's yaw about ``up`` (``&up=z``, the
                     default, or ``y``); other query keys go to the library as its settings. Pose time
                     is this computer's monotonic clock at each frame (the library gives none); a
                     frame without the body sends nothing, so the stale-pose watchdog stops the robot.

Command sinks (``--commands``):
``udp://HOST:PORT``        one ASCII line ``t,name,left,right`` per command, echoing the pose time.
``stdout``                 the same lines on standard output.
``radio+udp://HOST:PORT``  the OctoRoACH SET_THRUST_CLOSED_LOOP packet as the datagram.
``serial:DEVICE``          the packet in an XBee API frame on a serial port (pyserial, the
                           ``radio`` extra); ``serial:/dev/ttyUSB0?baud=57600&dest=0x2052``.
"""

from __future__ import annotations

import math
import queue
import select
import socket
import sys
import threading
import time
from urllib.parse import parse_qs, urlsplit

import numpy as np

from srhc_pde.core.errors import one_line
from srhc_pde.core.geometry import planar_pose

from .radio import thrust_payload, xbee_tx_frame

__all__ = ["TransportError", "parse_pose", "open_pose_source", "open_command_sink", "command_line", "udp_address"]


class TransportError(ValueError):
    """A transport URL or device that cannot be used."""


def parse_pose(line: str) -> tuple[float, float, float, float]:
    """``t,x,y,theta`` → floats; ``ValueError`` for anything else (NaN is passed through)."""
    parts = line.strip().split(",")
    if len(parts) != 4:
        raise ValueError(f"expected 4 comma-separated fields t,x,y,theta, got {len(parts)}")
    return tuple(float(p) for p in parts)  # type: ignore[return-value]


def command_line(t: float, cmd) -> str:
    """The ASCII command datagram: ``t,name,left,right``."""
    return f"{t:.6f},{cmd.name},{cmd.gains[0]},{cmd.gains[1]}"


def udp_address(url, default_host="127.0.0.1") -> tuple[str, int]:
    """``(host, port)`` of a ``udp://HOST:PORT`` URL (the host defaults to ``default_host``)."""
    parts = urlsplit(url)
    if not parts.port:
        raise TransportError(f"{url}: needs a port, e.g. udp://127.0.0.1:9000")
    return parts.hostname or default_host, parts.port


class UdpPoseSource:
    """Datagrams on a bound UDP socket; after each receive the queue is drained so the newest pose wins."""

    def __init__(self, host: str, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, port))
        except OSError as exc:
            raise TransportError(f"udp://{host}:{port}: cannot bind ({exc.strerror or exc})") from None
        self.address = self.sock.getsockname()
        self.sock.setblocking(False)
        self.exhausted = False

    def receive(self, timeout: float):
        """``(lines, receive_ns)`` with the datagrams that arrived (newest last), or None on timeout."""
        ready, _, _ = select.select([self.sock], [], [], max(timeout, 1e-3))
        if not ready:
            return None
        recv_ns = time.perf_counter_ns()
        lines = []
        while True:  # everything queued, without blocking (the socket is non-blocking)
            try:
                lines.append(self.sock.recv(2048).decode("ascii", "replace"))
            except (BlockingIOError, InterruptedError):
                break
        return (lines, recv_ns) if lines else None

    def close(self):
        self.sock.close()


class LinePoseSource:
    """Lines from a text stream read by a background thread (standard input)."""

    def __init__(self, stream):
        self.q: queue.Queue = queue.Queue()
        self.exhausted = False

        def pump():
            for line in stream:
                self.q.put(line)
            self.q.put(None)

        threading.Thread(target=pump, daemon=True).start()

    def receive(self, timeout: float):
        try:
            line = self.q.get(timeout=max(timeout, 1e-3))
        except queue.Empty:
            return None
        if line is None:
            self.exhausted = True
            return None
        return [line], time.perf_counter_ns()

    def close(self):
        pass


class ReplayPoseSource:
    """The lines of a pose log, paced by their time stamps divided by ``speed`` (0: no pacing)."""

    def __init__(self, path: str, speed: float = 1.0):
        try:
            with open(path) as fh:
                self.lines = [ln for ln in fh if ln.strip()]
        except OSError as exc:
            raise TransportError(f"{path}: cannot read the pose log ({exc.strerror or exc})") from None
        if self.lines and not self.lines[0].strip()[0:1].lstrip("-").replace(".", "").isdigit():
            self.lines = self.lines[1:]  # header
        self.speed = speed
        self.i = 0
        self.t0_log = None
        self.t0_wall = None
        self.exhausted = False

    def receive(self, timeout: float):
        if self.i >= len(self.lines):
            self.exhausted = True
            return None
        line = self.lines[self.i]
        if self.speed > 0:
            try:
                t = float(line.split(",")[0])
            except ValueError:
                t = None
            if t is not None and math.isfinite(t):
                if self.t0_log is None:
                    self.t0_log, self.t0_wall = t, time.monotonic()
                wait = self.t0_wall + (t - self.t0_log) / self.speed - time.monotonic()
                if wait > timeout:
                    time.sleep(timeout)
                    return None
                if wait > 0:
                    time.sleep(wait)
        self.i += 1
        return [line], time.perf_counter_ns()

    def close(self):
        pass


class MocapPoseSource:
    """Frames of a motion-capture system read by a background thread; the newest pose wins."""

    def __init__(self, url: str):
        try:
            import motioncapture  # the optional 'mocap' extra
        except ImportError:
            raise TransportError(f"{url}: a motion-capture source needs motioncapture: "
                                 "pip install 'srhc-pde[mocap]'") from None
        rest = url[len("mocap:"):]
        target, _, query = rest.partition("?")
        settings = {k: v[-1] for k, v in parse_qs(query).items()}
        self.body = settings.pop("body", "")
        self.up = settings.pop("up", "z")
        if not self.body:
            raise TransportError(f"{url}: name the rigid body, e.g. mocap:vicon://HOST?body=octoroach")
        if self.up not in ("y", "z"):
            raise TransportError(f"{url}: up must be y or z, got {self.up!r}")
        kind, sep, host = target.partition("://")
        if sep:
            settings["hostname"] = host
        try:
            self.mc = motioncapture.connect(kind, settings)
        except Exception as exc:  # the library raises RuntimeError and others for a bad type or host
            raise TransportError(f"{url}: cannot connect ({one_line(exc)})") from None
        self.q: queue.Queue = queue.Queue()
        self.exhausted = False
        self.error = None
        self.closed = False
        self.t0 = time.monotonic()
        self.thread = threading.Thread(target=self._pump, daemon=True)
        self.thread.start()

    def _pump(self):
        while not self.closed:
            try:
                self.mc.waitForNextFrame()
                rb = self.mc.rigidBodies.get(self.body)
            except Exception as exc:  # a dropped connection: reported by receive(), retried
                self.error = exc
                time.sleep(0.1)
                continue
            if rb is None:
                continue
            t = time.monotonic() - self.t0
            r = rb.rotation
            (x, y), th = (v[0] for v in planar_pose(1000.0 * np.asarray([rb.position], float),
                                                    [[r.x, r.y, r.z, r.w]], self.up))
            self.q.put(f"{t:.6f},{x:.3f},{y:.3f},{th:.6f}")

    def receive(self, timeout: float):
        if self.error is not None:
            exc, self.error = self.error, None
            raise OSError(f"motion capture: {exc}")
        try:
            lines = [self.q.get(timeout=max(timeout, 1e-3))]
        except queue.Empty:
            return None
        recv_ns = time.perf_counter_ns()
        while True:
            try:
                lines.append(self.q.get_nowait())
            except queue.Empty:
                return lines, recv_ns

    def close(self):
        """Stop reading frames and release the library's client (its threads must end before exit)."""
        self.closed = True
        self.thread.join(timeout=2.0)
        if not self.thread.is_alive():
            del self.mc


def open_pose_source(url: str):
    """A pose source for ``url`` (see the module docstring)."""
    if url == "stdin":
        return LinePoseSource(sys.stdin)
    if url.startswith("replay:"):
        rest = url[len("replay:"):]
        path, _, query = rest.partition("?")
        speed = float(parse_qs(query).get("speed", ["1"])[0])
        return ReplayPoseSource(path, speed)
    if url.startswith("udp://"):
        return UdpPoseSource(*udp_address(url))
    if url.startswith("mocap:"):
        return MocapPoseSource(url)
    raise TransportError(f"unknown pose source {url!r}; valid: udp://HOST:PORT, stdin, replay:FILE, "
                         "mocap:KIND://HOST?body=NAME")


class UdpLineSink:
    def __init__(self, host, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dest = (host, port)

    def send(self, t, cmd, run_ms) -> int:
        return self.sock.sendto(command_line(t, cmd).encode("ascii"), self.dest)

    def close(self):
        self.sock.close()


class StdoutSink:
    def send(self, t, cmd, run_ms) -> int:
        line = command_line(t, cmd) + "\n"
        sys.stdout.write(line)
        sys.stdout.flush()
        return len(line)

    def close(self):
        pass


class RadioUdpSink:
    def __init__(self, host, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dest = (host, port)

    def send(self, t, cmd, run_ms) -> int:
        return self.sock.sendto(thrust_payload(cmd.gains[0], cmd.gains[1], run_ms), self.dest)

    def close(self):
        self.sock.close()


class SerialRadioSink:
    def __init__(self, device, baud=57600, dest=0xFFFF):
        try:
            import serial  # pyserial, the optional 'radio' extra
        except ImportError:
            raise TransportError("a serial radio needs pyserial: pip install 'srhc-pde[radio]'") from None
        try:
            self.port = serial.Serial(device, baudrate=baud, timeout=0)
        except Exception as exc:  # pyserial raises SerialException (an OSError subclass) and others
            raise TransportError(f"serial:{device}: cannot open ({exc})") from None
        self.dest = dest

    def send(self, t, cmd, run_ms) -> int:
        return self.port.write(xbee_tx_frame(thrust_payload(cmd.gains[0], cmd.gains[1], run_ms), self.dest))

    def close(self):
        self.port.close()


def open_command_sink(url: str):
    """A command sink for ``url`` (see the module docstring)."""
    if url == "stdout":
        return StdoutSink()
    if url.startswith("udp://"):
        return UdpLineSink(*udp_address(url))
    if url.startswith("radio+udp://"):
        return RadioUdpSink(*udp_address("udp://" + url[len("radio+udp://"):]))
    if url.startswith("serial:"):
        device, _, query = url[len("serial:"):].partition("?")
        q = parse_qs(query)
        return SerialRadioSink(device, int(q.get("baud", ["57600"])[0]), int(q.get("dest", ["0xFFFF"])[0], 0))
    raise TransportError(f"unknown command sink {url!r}; valid: udp://HOST:PORT, stdout, radio+udp://HOST:PORT, "
                         "serial:DEVICE")
