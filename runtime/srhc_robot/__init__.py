"""srhc_robot: the on-robot control program (``srhc-robot``).

Loads a controller bundle (``srhc-pde export``), reads poses from a transport, steps the shared
:class:`srhc_pde.core.controller.SwitchingController` and writes commands to a transport, with
watchdogs that send Stop whenever it cannot trust its input. Imports numpy, the standard
library and the numpy-only parts of srhc_pde (scipy, pyamg, meshio and matplotlib are never
imported; pyserial only for a serial radio).
"""

__all__ = ["ControlLoop", "open_pose_source", "open_command_sink", "thrust_payload", "xbee_tx_frame"]

_WHERE = {"ControlLoop": "loop", "open_pose_source": "transports", "open_command_sink": "transports",
          "thrust_payload": "radio", "xbee_tx_frame": "radio"}


def __getattr__(name):
    """Imported on first use, so ``srhc-robot`` installs its signal handlers before numpy loads."""
    if name not in _WHERE:
        raise AttributeError(f"module 'srhc_robot' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
