"""srhc_robot: the on-robot control program (``srhc-robot``).

Loads a controller bundle (``srhc-pde export``), reads poses from a transport, steps the shared
:class:`srhc_pde.controller.SwitchingController` and writes commands to a transport, with
watchdogs that send Stop whenever it cannot trust its input. Imports numpy, the standard
library and the numpy-only parts of srhc_pde (scipy, pyamg, meshio and matplotlib are never
imported; pyserial only for a serial radio).
"""

__all__ = ["ControlLoop", "open_pose_source", "open_command_sink", "thrust_payload", "xbee_tx_frame"]

from .loop import ControlLoop
from .radio import thrust_payload, xbee_tx_frame
from .transports import open_command_sink, open_pose_source
