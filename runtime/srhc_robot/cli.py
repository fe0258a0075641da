"""``srhc-robot``: run an exported controller bundle on the robot.

    srhc-robot --bundle BUNDLE --pose udp://HOST:PORT --commands udp://HOST:PORT [--log FILE]
               [--station tcp://HOST:PORT [--key FILE]]

Exit codes: 0 when the mission completed (or the input ended, or a signal stopped it, after
sending Stop; a signal before the loop starts ends it before any command is sent), 2 for bad
arguments, an unreadable bundle or an unusable transport.
"""

from __future__ import annotations

import argparse
import math
import signal
import sys
import time

__all__ = ["main"]


def build_parser():
    p = argparse.ArgumentParser(prog="srhc-robot", description="run an srhc-pde controller bundle on the robot")
    p.add_argument("--bundle", required=True, help="controller bundle from `srhc-pde export`")
    p.add_argument("--pose", required=True, help="pose source: udp://HOST:PORT, stdin, replay:FILE[?speed=S] or "
                   "mocap:KIND://HOST?body=NAME")
    p.add_argument("--commands", required=True,
                   help="command sink: udp://HOST:PORT, stdout, radio+udp://HOST:PORT or serial:DEVICE[?baud=&dest=]")
    p.add_argument("--log", default=None, help="CSV log of every step (appended, flushed per line)")
    p.add_argument("--timeout", type=float, default=1.0, help="stale-pose watchdog, s (default 1)")
    p.add_argument("--run-ms", type=int, default=500, help="run time of each command on the robot, ms (default 500)")
    p.add_argument("--max-speed", type=float, default=None,
                   help="fastest plausible motion for the jump check, mm/s (default 2x the profile's fastest command)")
    p.add_argument("--max-wall", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--station", default=None, metavar="tcp://HOST:PORT",
                   help="the ground station (srhc-pde station): report poses and events, fly the legs it sends; "
                        "without an answer the robot flies the bundle alone")
    p.add_argument("--key", default=None, metavar="FILE", help="the station link's shared key (HMAC-SHA256)")
    p.add_argument("--heading-offset", type=float, default=0.0, metavar="DEG",
                   help="add this to every pose's heading, degrees: the angle from the tracked body's x axis to the "
                        "robot's forward direction (as srhc-pde identify reports it; default 0)")
    return p


def _interrupt(signum, frame):
    raise KeyboardInterrupt(signal.Signals(signum).name)


def main(argv=None) -> int:
    t_start = time.perf_counter()
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    previous = signal.signal(signal.SIGTERM, _interrupt)  # SIGTERM while loading ends as SIGINT does
    try:
        return _run(args, t_start)
    except KeyboardInterrupt as exc:  # only before the loop (it handles signals itself) or after it
        print(f"srhc-robot: {str(exc) or 'SIGINT'} outside the control loop; no command was being sent",
              file=sys.stderr, flush=True)
        return 0
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(args, t_start) -> int:
    from srhc_pde.core.bundle import BundleError, load_bundle

    from .loop import ControlLoop
    from .transports import TransportError, open_command_sink, open_pose_source

    if not math.isfinite(args.heading_offset):
        print(f"srhc-robot: error: --heading-offset must be a finite number of degrees, got {args.heading_offset!r}",
              file=sys.stderr)
        return 2
    try:
        bundle = load_bundle(args.bundle)
        bundle.verify()  # every record, before the first command: a damaged leg is refused now, not at its switch
        source = open_pose_source(args.pose)
        sink = open_command_sink(args.commands)
    except (BundleError, TransportError, ValueError, OSError) as exc:
        print(f"srhc-robot: error: {exc}", file=sys.stderr)
        return 2
    link = None
    if args.station:
        from srhc_pde.core.link import LinkError, read_key

        from .station import LinkedController, StationLink

        try:
            key = read_key(args.key) if args.key else None
            link = StationLink(args.station, bundle, key, log=lambda line: print(f"srhc-robot: {line}", file=sys.stderr,
                                                                                  flush=True))
        except (LinkError, TransportError) as exc:
            print(f"srhc-robot: error: {exc}", file=sys.stderr)
            return 2
        controller = LinkedController(bundle, link)
    else:
        controller = bundle.controller()
    max_speed = args.max_speed if args.max_speed is not None else 2.0 * float(max(bundle.profile.speeds))
    loop = ControlLoop(controller, source, sink, log_path=args.log, timeout_s=args.timeout, max_speed=max_speed,
                       run_ms=args.run_ms, heading_offset=math.radians(args.heading_offset))
    print(f"srhc-robot: {bundle.manifest.get('mission')!r}, {len(bundle.legs)} legs, ready in "
          f"{time.perf_counter() - t_start:.2f} s; poses from {args.pose}, commands to {args.commands}",
          file=sys.stderr, flush=True)
    reason = loop.run(max_wall_s=args.max_wall)
    source.close()
    sink.close()
    if link is not None:
        link.close()
        print("srhc-robot: station link: " + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in link.counts.items()),
              file=sys.stderr, flush=True)
    counts = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in loop.counts.items())
    print(f"srhc-robot: {reason}; {counts}; leg {controller.leg}, done {controller.done}", file=sys.stderr, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
