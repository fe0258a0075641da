"""OctoRoACH base-station packets (DESIGN §7).

The robot's radio protocol: each packet is ``status byte, command byte, payload`` with
little-endian ``struct`` packing. Leg-speed setpoints use SET_THRUST_CLOSED_LOOP (0x81) with
payload ``5h``: left setpoint, left run time (ms), right setpoint, right run time (ms),
telemetry flag. The robot runs a setpoint for its run time and then idles, so a short run time
makes the robot stop by itself if the controller stops sending.

Over the XBee 802.15.4 radio in API mode the packet travels as the RF data of a TX request
(16-bit address) frame: ``0x7E``, length (big-endian), ``0x01``, frame id, destination address,
options, RF data, checksum (0xFF minus the low byte of the sum of the frame data).
"""

from __future__ import annotations

import struct

__all__ = ["SET_THRUST_CLOSED_LOOP", "thrust_payload", "xbee_tx_frame", "parse_xbee_tx_frame"]

SET_THRUST_CLOSED_LOOP = 0x81


def thrust_payload(left: int, right: int, run_ms: int, telemetry: int = 0, status: int = 0) -> bytes:
    """The SET_THRUST_CLOSED_LOOP packet for motor gains ``left``, ``right`` held ``run_ms`` ms."""
    for name, v in (("left", left), ("right", right), ("run_ms", run_ms)):
        if not -32768 <= int(v) <= 32767:
            raise ValueError(f"{name} = {v} does not fit a signed 16-bit field")
    return struct.pack("<BB5h", status, SET_THRUST_CLOSED_LOOP, int(left), int(run_ms), int(right), int(run_ms),
                       int(telemetry))


def xbee_tx_frame(rf_data: bytes, dest: int = 0xFFFF, frame_id: int = 0) -> bytes:
    """An XBee API TX request (16-bit address) frame carrying ``rf_data``."""
    frame = bytes([0x01, frame_id & 0xFF, (dest >> 8) & 0xFF, dest & 0xFF, 0x00]) + rf_data
    checksum = 0xFF - (sum(frame) & 0xFF)
    return b"\x7e" + struct.pack(">H", len(frame)) + frame + bytes([checksum])


def parse_xbee_tx_frame(data: bytes) -> tuple[int, bytes]:
    """Inverse of :func:`xbee_tx_frame`: ``(dest, rf_data)``; raises ``ValueError`` on a bad frame."""
    if len(data) < 9 or data[0] != 0x7E:
        raise ValueError("not an XBee API frame")
    (length,) = struct.unpack(">H", data[1:3])
    frame = data[3:3 + length]
    if len(frame) != length or len(data) != 4 + length or (sum(frame) + data[-1]) & 0xFF != 0xFF:
        raise ValueError("bad XBee frame length or checksum")
    if frame[0] != 0x01:
        raise ValueError(f"not a TX request frame (API id 0x{frame[0]:02x})")
    return (frame[2] << 8) | frame[3], frame[5:]
