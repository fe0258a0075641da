"""The ground station link's wire format: framed, optionally signed messages (standard library only).

A frame is::

    b"SRHC" | header length (u32, big-endian) | payload length (u32) | header | payload | [MAC]

``header`` is UTF-8 JSON with at least ``type`` (str) and ``seq`` (int, strictly increasing per
sender and connection); ``payload`` is bytes (a leg record bundle, or empty). With a key, the
sender appends an HMAC-SHA256 (32 bytes) over everything before it and sets ``"signed": true``
in the header; a receiver that has a key refuses a frame that is unsigned, wrongly signed, or
whose ``seq`` is not above the last one it accepted (a replay), and counts each.

Messages (``type``):

station → robot
    ``plan``: ``generation`` (int), ``legs`` [{``id``, ``pose`` [x mm, y mm, φ rad], ``key`` (the
    field's record key), ``record`` (index of the field in the payload bundle, or null: a
    placement-only record for a field the robot already holds)}], ``switch`` (``"now"``, or
    ``"at_waypoint"`` with ``after``: the id of the leg whose goal the plan starts from),
    ``invalidate`` (ids) and ``partial`` (true: the legs begin a re-plan whose later legs follow
    in a later plan, so the last leg's goal is not the final goal; absent or false otherwise).
    The payload is a bundle (:mod:`srhc_pde.core.bundle`) holding the new fields, each record
    checked against its checksum before use.
    ``invalidate``: ``generation``, ``ids``: legs an arena change reached (fly them no more).
robot → station
    ``hello``: ``mission``, ``legs`` (ids of the bundle's legs), ``leg_keys`` (their record keys),
    ``keys`` (every record key it holds).
    ``pose``: ``t``, ``x``, ``y``, ``theta``, ``leg`` (id), ``generation``.
    ``event``: ``t``, ``what`` (a switch, an exit, a Stop and why, a refused record).
    ``ack``: ``ack`` (the acknowledged seq), ``ok``, ``error``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import struct
from pathlib import Path

from .errors import SrhcError

__all__ = ["LinkError", "MAGIC", "MAX_FRAME", "encode_frame", "FrameReader", "read_key", "record_key"]

MAGIC = b"SRHC"
#: The largest frame accepted (bytes): a few leg records.
MAX_FRAME = 256 << 20
_MAC = 32


class LinkError(SrhcError):
    """A link message that cannot be used (malformed, unsigned, wrongly signed, replayed)."""


def read_key(path) -> bytes:
    """The shared key in ``path`` (its bytes, surrounding whitespace stripped; at least 16)."""
    p = Path(path)
    try:
        key = p.read_bytes().strip()
    except OSError as exc:
        raise LinkError(f"{p}: cannot read the link key ({exc.strerror or exc})") from None
    if len(key) < 16:
        raise LinkError(f"{p}: the link key must be at least 16 bytes, got {len(key)}")
    return key


def record_key(domain_digest: str, grid: dict, model: dict | None, policy: str | None = None) -> str:
    """The key of a field record: its domain (leg frame), grid and model, and for a field that
    carries a best policy (flown instead of ω*) the policy's digest; equal keys, one field."""
    parts = [domain_digest, grid, model] + ([] if policy is None else [policy])
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=float).encode()).hexdigest()[:20]


def encode_frame(header: dict, payload: bytes = b"", key: bytes | None = None) -> bytes:
    """One frame (see the module docstring); ``header`` must hold ``type`` and ``seq``."""
    head = dict(header, signed=key is not None)
    hb = json.dumps(head, separators=(",", ":")).encode("utf-8")
    body = MAGIC + struct.pack(">II", len(hb), len(payload)) + hb + payload
    return body + (hmac.new(key, body, hashlib.sha256).digest() if key is not None else b"")


class FrameReader:
    """Splits a byte stream into verified messages: ``feed(data)`` returns ``[(header, payload)]``
    and counts what it refused in ``refused`` (``malformed``, ``unsigned``, ``bad_signature``,
    ``replayed``), with the last reason in ``last_error``. A malformed stream (bad magic, a
    length over :data:`MAX_FRAME`) cannot be resynchronised: ``broken`` is set and the
    connection should be dropped."""

    def __init__(self, key: bytes | None = None):
        self.key = key
        self.buf = bytearray()
        self.last_seq = -1
        self.refused = {"malformed": 0, "unsigned": 0, "bad_signature": 0, "replayed": 0}
        self.last_error = ""
        self.broken = False

    def _refuse(self, kind: str, why: str) -> None:
        self.refused[kind] += 1
        self.last_error = why

    def feed(self, data: bytes) -> list[tuple[dict, bytes]]:
        self.buf += data
        out = []
        while len(self.buf) >= 12 and not self.broken:
            if bytes(self.buf[:4]) != MAGIC:
                self.broken = True
                self._refuse("malformed", "bad frame magic: not a srhc-pde link")
                break
            hl, pl = struct.unpack(">II", self.buf[4:12])
            if hl + pl > MAX_FRAME:
                self.broken = True
                self._refuse("malformed", f"frame of {hl + pl} bytes is over the {MAX_FRAME} limit")
                break
            need = 12 + hl + pl
            if len(self.buf) < need:
                break
            try:
                head = json.loads(bytes(self.buf[12:12 + hl]).decode("utf-8"))
                if not isinstance(head, dict) or not isinstance(head.get("type"), str) or \
                        not isinstance(head.get("seq"), int):
                    raise ValueError("the header needs 'type' (str) and 'seq' (int)")
            except (UnicodeDecodeError, ValueError) as exc:
                del self.buf[:need]
                self._refuse("malformed", f"bad frame header ({exc})")
                continue
            signed = head.get("signed") is True
            total = need + (_MAC if signed else 0)
            if len(self.buf) < total:
                break
            body, mac = bytes(self.buf[:need]), bytes(self.buf[need:total])
            payload = body[12 + hl:]
            del self.buf[:total]
            if self.key is not None:
                if not signed:
                    self._refuse("unsigned", f"unsigned {head['type']!r} message refused (the link has a key)")
                    continue
                if not hmac.compare_digest(mac, hmac.new(self.key, body, hashlib.sha256).digest()):
                    self._refuse("bad_signature", f"{head['type']!r} message with a wrong signature refused")
                    continue
            if head["seq"] <= self.last_seq:
                self._refuse("replayed", f"{head['type']!r} message seq {head['seq']} not after {self.last_seq}: "
                                         "a replay, refused")
                continue
            self.last_seq = head["seq"]
            out.append((head, payload))
        return out
