"""The live view: the channels of :mod:`srhc_pde.viz.scene` served over the Foxglove WebSocket
protocol while a robot flies (``srhc-pde watch``; the ground station's ``--foxglove PORT``).

The numpy-only robot cannot serve it, so the desktop side does: :class:`LiveView` holds a
Foxglove SDK WebSocket server (the ``viz`` extra) and logs the scene (arena, plan, legs and
their fields) and, at each pose, the pose, trail and command. The scene is logged again
whenever a client subscribes to one of its channels, so a viewer that connects mid-flight sees
it. Bad or partial input (a pose line that does not parse, a non-finite pose) is skipped and
counted, never fatal. :func:`watch` is ``srhc-pde watch``: poses from any of ``srhc-robot``'s
pose sources, commands from the bundle's own controller (the robot's, on the same poses).
"""

from __future__ import annotations

import math
import threading
import time

from .viz.scene import SceneChannels, command_record, foxglove_sdk

__all__ = ["LiveView", "watch", "command_of"]

#: The scene's topics: a subscription to one of them logs the scene again.
SCENE_TOPICS = ("/arena", "/plan", "/legs")


def command_of(cmd, run: int = 0) -> dict:
    """A :class:`~srhc_pde.core.controller.Command` as a ``srhc_pde.Command`` record."""
    return command_record(run, cmd.leg, cmd.name, cmd.gains, cmd.omega, cmd.rate, cmd.speed, cmd.reason)


class LiveView:
    """A Foxglove WebSocket server with the scene's channels.

    Parameters
    ----------
    port : int
        TCP port (0: any free port; :attr:`port` tells which).
    host : str
        Interface to listen on (loopback unless told otherwise).
    name : str
        The server's name, as Foxglove shows it.
    """

    def __init__(self, port: int = 8765, host: str = "127.0.0.1", name: str = "srhc-pde"):
        fg = foxglove_sdk()
        from foxglove.websocket import ServerListener

        self.context = fg.Context()
        self.channels = SceneChannels(self.context)
        self._scene = None  # (legs, arena_free, path_mm, waypoints_mm)
        self._lock = threading.Lock()
        self.counts = {"steps": 0, "skipped": 0, "scenes": 0}
        view = self

        class Listener(ServerListener):
            def on_subscribe(self, client, channel):
                if channel.topic in SCENE_TOPICS:
                    view._log_scene()

        self.server = fg.start_server(name=name, host=host, port=int(port), context=self.context,
                                      server_listener=Listener())
        self.port = self.server.port

    def show_plan(self, legs, arena_free=None, path_mm=None, waypoints_mm=None) -> None:
        """The plan to show (and show again to every new viewer): legs (with their fields), the
        arena's free space, the reference path and waypoints (mm)."""
        with self._lock:
            self._scene = (list(legs), arena_free, path_mm, waypoints_mm)
        self._log_scene()

    def _log_scene(self) -> None:
        with self._lock:
            if self._scene is None:
                return
            legs, free, path, wps = self._scene
            ns, ch = time.time_ns(), self.channels
            if free is not None:
                ch.log_arena(free, ns)
            if path is not None:
                ch.log_plan(path, wps if wps is not None else path, ns)
            ch.log_legs(legs, ns)
            ch.log_fields(legs, ns)
            self.counts["scenes"] += 1

    def step(self, x_mm: float, y_mm: float, theta: float, command, ns: int | None = None) -> bool:
        """Show one control step (``command``: a Command or a ``srhc_pde.Command`` record); a
        non-finite pose is skipped and counted. Returns whether it was shown."""
        try:
            pose = [float(v) for v in (x_mm, y_mm, theta)]
            record = command if isinstance(command, dict) else command_of(command)
        except (TypeError, ValueError, AttributeError):
            pose = None
        if pose is None or not all(math.isfinite(v) for v in pose):
            self.counts["skipped"] += 1
            return False
        with self._lock:
            self.channels.log_step(time.time_ns() if ns is None else int(ns), *pose, record)
            self.counts["steps"] += 1
        return True

    def event(self, source: str, kind: str, detail: dict) -> None:
        """Show a robot's or a station's event."""
        with self._lock:
            self.channels.log_event(time.time_ns(), source, kind, detail)

    def close(self) -> None:
        self.server.stop()


def watch(pose_url: str, bundle_path, port: int = 8765, host: str = "127.0.0.1", max_wall_s: float | None = None,
          progress=None) -> dict:
    """``srhc-pde watch``: serve the live view of a robot flying ``bundle_path``, its poses from
    ``pose_url`` (any ``srhc-robot --pose`` source), its commands those of the bundle's controller
    on the same poses. Runs until the pose source ends, ``max_wall_s`` or Ctrl-C; returns the counts."""
    from srhc_robot.transports import open_pose_source, parse_pose

    from .core.bundle import load_bundle

    bundle = load_bundle(bundle_path)
    ctrl = bundle.controller()
    view = LiveView(port, host)
    say = progress or (lambda m: None)
    say(f"live view on ws://{host}:{view.port} (open it in Foxglove: Open connection, Foxglove WebSocket)")
    view.show_plan(list(bundle.legs), waypoints_mm=None)
    source = open_pose_source(pose_url)
    start = time.monotonic()
    try:
        while max_wall_s is None or time.monotonic() - start < max_wall_s:
            got = source.receive(0.25)
            if got is None:
                if getattr(source, "exhausted", False):
                    break
                continue
            for line in got[0]:
                try:
                    t, x, y, th = parse_pose(line)
                except ValueError:
                    t = x = y = th = math.nan
                if not all(math.isfinite(v) for v in (t, x, y, th)):
                    view.counts["skipped"] += 1
                    continue
                view.step(x, y, th, ctrl.step(x, y, th, t))
    except KeyboardInterrupt:
        pass
    finally:
        source.close()
        view.close()
    return dict(view.counts)
