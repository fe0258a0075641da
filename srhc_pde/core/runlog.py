"""The robot's run log (``srhc-robot --log``): one CSV row per command sent, written by the
control loop and read back by :func:`~srhc_pde.lab.readers.read_runtime_log`."""

__all__ = ["LOG_COLUMNS"]

#: The header of the log: wall-clock time (s), pose time (s), the pose (mm, mm, rad), the leg, ω*
#: (rad/s), the command and its gains, why it was Stop, and the pose-to-command latency (µs).
LOG_COLUMNS = ("wall_s", "t", "x", "y", "theta", "leg", "omega", "command", "left", "right", "reason", "latency_us")
