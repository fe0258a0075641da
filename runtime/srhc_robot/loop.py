"""The control loop: pose in, controller step, command out, with watchdogs and a crash-proof log.

Safety rules (each Stop is sent at once and logged with its reason):
- no valid pose for ``timeout_s`` (default 1 s): Stop, repeated every ``timeout_s`` while stale;
- a malformed datagram: counted, logged, ignored (no command);
- a non-finite pose, a pose outside the current domain, time going backwards: Stop (the
  controller's own rules);
- a pose that jumped farther than the robot can move (``max_speed`` × Δt + ``jump_slack`` mm):
  Stop; the new pose becomes the reference, so one motion-capture glitch costs one Stop. Δt is
  the pose clock's, but at most the wall time since the reference + 1 s, so a pose clock that
  jumps forward does not widen the check;
- poses that arrive together: the newest by its time stamp is stepped, the others superseded;
- a pose not newer than the last one stepped: a duplicate or a late (reordered) datagram when it
  is at most ``reorder_window_s`` older, ignored (counted and logged, no command); older than
  that, the pose clock went back (a restarted motion-capture system): Stop once, and the
  controller takes the new clock from the next pose on;
- SIGINT / SIGTERM, end of input, or any internal error: Stop is sent before the loop returns.
While the robot stands at a Stop of its controller (e.g. waiting for the ground station's plan),
a controller with ``plan_ready()`` is asked every :data:`ARRIVAL_POLL_S` whether a plan it flies
at once has arrived; if so, the last pose (still the robot's: it stands still) is stepped again
at once instead of waiting up to a pose period for the next one.
Every command carries a short run time (``run_ms``), so the robot idles by itself if this
program dies. The CSV log is line-buffered and flushed per line, so it survives a crash.
"""

from __future__ import annotations

import math
import signal
import time

from srhc_pde.core.commands import STOP
from srhc_pde.core.controller import Command
from srhc_pde.core.runlog import LOG_COLUMNS

from .transports import parse_pose

__all__ = ["ControlLoop", "LOG_COLUMNS", "ARRIVAL_POLL_S"]

#: How often (s) the loop looks for an arrived plan while the robot stands at a Stop.
ARRIVAL_POLL_S = 0.02


class ControlLoop:
    """Run a controller between a pose source and a command sink.

    Parameters
    ----------
    controller : SwitchingController
    source, sink
        From :func:`~srhc_robot.transports.open_pose_source` / ``open_command_sink``.
    log_path : str, optional
        CSV log of every step.
    timeout_s : float
        Stale-pose watchdog.
    max_speed : float
        Fastest the robot can move (mm/s), for the jump check.
    run_ms : int
        Run time of each command on the robot.
    reorder_window_s : float
        A pose at most this much older than the last one stepped is a late datagram (ignored);
        older, the pose clock went back.
    """

    def __init__(self, controller, source, sink, log_path=None, timeout_s: float = 1.0, max_speed: float = 40.0,
                 jump_slack: float = 10.0, run_ms: int = 500, reorder_window_s: float = 1.0,
                 heading_offset: float = 0.0):
        self.controller, self.source, self.sink = controller, source, sink
        self.heading_offset = float(heading_offset)  # rad, added to every pose's heading
        self.timeout_s, self.max_speed, self.jump_slack, self.run_ms = timeout_s, max_speed, jump_slack, run_ms
        self.reorder_window_s = reorder_window_s
        self.log = open(log_path, "a", buffering=1) if log_path else None
        self.counts = {"poses": 0, "malformed": 0, "stops": 0, "stale": 0, "jumps": 0, "superseded": 0,
                       "duplicates": 0, "out_of_order": 0, "clock_jumps": 0, "log_lines": 0}
        if self.log is not None and self.log.tell() == 0:
            self._write(",".join(LOG_COLUMNS))
        self.last_pose = None  # (t, x, y, monotonic wall time): the reference of the jump check
        self.last_valid_wall = None
        self.stop_requested = None
        self.standing = None  # (t, x, y, theta, wall time) of the pose stepped to a controller's Stop

    # -- output -------------------------------------------------------------------------------
    def _stop_command(self, reason: str) -> Command:
        return self.controller.stop_command(reason, done=self.controller.done)

    def _last_time(self) -> float:
        """The last accepted pose's time (s), for a Stop no pose asked for (0 before any pose)."""
        return self.last_pose[0] if self.last_pose is not None else 0.0

    def _emit(self, t, pose, cmd: Command, recv_ns=None):
        try:
            self.sink.send(t, cmd, self.run_ms)
        except OSError as exc:
            cmd = Command(cmd.name, cmd.gains, cmd.omega, cmd.rate, cmd.speed, cmd.leg, cmd.done,
                          f"{cmd.reason}; send failed: {exc}".strip("; "), cmd.index)
        latency = (time.perf_counter_ns() - recv_ns) if recv_ns is not None else None
        if cmd.name == STOP:
            self.counts["stops"] += 1
        if self.log is not None:
            x, y, th = pose if pose is not None else (math.nan, math.nan, math.nan)
            row = [f"{time.time():.6f}", f"{t:.6f}", f"{x:.3f}", f"{y:.3f}", f"{th:.5f}", str(cmd.leg),
                   f"{cmd.omega:.5f}", cmd.name, str(cmd.gains[0]), str(cmd.gains[1]),
                   '"' + cmd.reason.replace('"', "'") + '"', "" if latency is None else f"{latency / 1e3:.1f}"]
            self._write(",".join(row))

    def _log_event(self, reason: str):
        if self.log is not None:
            self._write(f"{time.time():.6f},,,,,,,event,,,\"{reason}\",")

    def _write(self, line: str):
        self.log.write(line + "\n")
        self.log.flush()
        self.counts["log_lines"] += 1

    # -- one pose -----------------------------------------------------------------------------
    def handle(self, lines, recv_ns: int):
        """Process the pose lines that arrived together: malformed ones are counted and logged,
        the newest valid one (by its time stamp) is stepped, the others are superseded. Returns
        the command sent (None when no line was a pose to step)."""
        poses = []
        for line in lines:
            try:
                t, x, y, th = parse_pose(line)
                poses.append((t, x, y, th + self.heading_offset))
            except ValueError as exc:
                self.counts["malformed"] += 1
                self._log_event(f"malformed pose datagram ignored ({exc}): {line.strip()[:60]!r}")
        if not poses:
            return None
        self.counts["superseded"] += len(poses) - 1
        pose = max(poses, key=lambda p: p[0] if math.isfinite(p[0]) else -math.inf)
        t, x, y, th = pose
        self.counts["poses"] += 1
        finite = all(math.isfinite(v) for v in (t, x, y, th))
        now = time.monotonic()
        last_t = self.controller.last_t
        if finite and t <= last_t:
            if last_t - t <= self.reorder_window_s:
                kind = "duplicates" if t == last_t else "out_of_order"
                self.counts[kind] += 1
                self._log_event(f"{'duplicate' if t == last_t else 'late'} pose at t = {t:.6f} s ignored "
                                f"(last stepped: {last_t:.6f} s)")
                return None
            self.counts["clock_jumps"] += 1
            self.standing = None  # the loop's own Stops: a new plan waits for the next pose
            self.controller.restart_clock()
            self.last_pose = (t, x, y, now)
            self.last_valid_wall = now
            cmd = self._stop_command(f"pose time went back {last_t - t:.1f} s (pose clock restarted?): "
                                     "Stop, the next poses use the new clock")
            self._emit(t, (x, y, th), cmd, recv_ns)
            return cmd
        if finite and self.last_pose is not None:
            t0, x0, y0, wall0 = self.last_pose
            dt = t - t0
            if dt > now - wall0 + 5.0:
                self.counts["clock_jumps"] += 1
                self._log_event(f"pose time jumped forward {dt:.1f} s in {now - wall0:.1f} s of wall time")
            dt = min(dt, now - wall0 + 1.0)
            moved = math.hypot(x - x0, y - y0)
            if dt > 0 and moved > self.max_speed * dt + self.jump_slack:
                self.counts["jumps"] += 1
                self.standing = None
                self.last_pose = (t, x, y, now)
                self.last_valid_wall = now
                cmd = self._stop_command(f"pose jumped {moved:.0f} mm in {dt:.2f} s, faster "
                                         f"than the robot can move ({self.max_speed:g} mm/s)")
                self._emit(t, (x, y, th), cmd, recv_ns)
                return cmd
        return self._step(t, x, y, th, now, recv_ns)

    def _step(self, t, x, y, th, now, recv_ns=None) -> Command:
        """Step the controller on an accepted pose and send its command."""
        try:
            cmd = self.controller.step(x, y, th, t)
        except Exception as exc:  # the controller does not raise, but the loop must never die
            cmd = self._stop_command(f"internal error: {type(exc).__name__}: {exc}")
        finite = all(math.isfinite(v) for v in (t, x, y, th))
        if finite and cmd.reason == "" or cmd.done:
            self.last_pose = (t, x, y, now)
            self.last_valid_wall = now
        # standing at the controller's Stop: a plan arriving now is flown from this pose (see run)
        self.standing = (t, x, y, th, now) if finite and cmd.name == STOP and not cmd.done else None
        self._emit(t if math.isfinite(t) else 0.0, (x, y, th), cmd, recv_ns)
        return cmd

    def _plan_arrived(self) -> bool:
        """Whether the robot stands at the controller's Stop, its pose fresh, and the controller has
        a plan to fly at once (``plan_ready``, the station link's controller)."""
        ready = getattr(self.controller, "plan_ready", None)
        return (ready is not None and self.standing is not None
                and time.monotonic() - self.standing[4] <= self.timeout_s and ready())

    # -- the loop -----------------------------------------------------------------------------
    def _on_signal(self, signum, frame):
        self.stop_requested = signal.Signals(signum).name

    def run(self, max_wall_s: float | None = None) -> str:
        """Run until the mission is done, the input ends, a signal arrives or ``max_wall_s`` passes.
        Returns why it ended; a Stop has been sent in every case."""
        previous = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                previous[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread: signals stay with the caller
                pass
        start = time.monotonic()
        self.last_valid_wall = start
        reason = "stopped"
        last_stale_stop = None
        try:
            while True:
                if self.stop_requested:
                    reason = f"signal {self.stop_requested}"
                    break
                now = time.monotonic()
                if max_wall_s is not None and now - start > max_wall_s:
                    reason = "time limit"
                    break
                wait = max(0.01, min(0.25, self.timeout_s - (now - self.last_valid_wall)))
                if self.standing is not None:
                    wait = min(wait, ARRIVAL_POLL_S)
                try:
                    got = self.source.receive(wait)
                except OSError as exc:  # a transport hiccup is logged, never fatal
                    self._log_event(f"pose source error: {exc}")
                    time.sleep(0.01)
                    got = None
                if got is None:
                    if getattr(self.source, "exhausted", False):
                        reason = "end of pose input"
                        break
                    if self._plan_arrived():  # standing still, so the last pose is where the robot is
                        t, x, y, th, _ = self.standing
                        self._log_event(f"a plan arrived during a Stop: the pose of t = {t:.6f} s stepped again")
                        cmd = self._step(t, x, y, th, time.monotonic())
                        if cmd.done:
                            reason = "mission complete"
                            break
                        continue
                    now = time.monotonic()
                    stale_for = now - self.last_valid_wall
                    if stale_for > self.timeout_s and (last_stale_stop is None or now - last_stale_stop >= self.timeout_s):
                        self.counts["stale"] += 1
                        last_stale_stop = now
                        self._emit(self._last_time(), None, self._stop_command(f"stale pose: none for {stale_for:.1f} s"))
                    continue
                cmd = self.handle(*got)
                if cmd is not None and cmd.done:
                    reason = "mission complete"
                    break
        finally:
            self._emit(self._last_time(), None, self._stop_command(f"loop ended: {reason}"))
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if self.log is not None:
                self.log.close()
        return reason
