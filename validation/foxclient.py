"""A minimal Foxglove WebSocket client for tests and benchmarks of the live view: the advertised
channels, subscriptions, and each message decoded with the schema its channel advertised
(protobuf through ``mcap-protobuf-support``, JSON as JSON). Needs ``websockets``."""

from __future__ import annotations

import base64
import contextlib
import json
import struct
import time

__all__ = ["FoxgloveClient"]

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


class FoxgloveClient:
    """Connects to ``ws://127.0.0.1:port`` (retrying for ``wait_s`` while the server starts)."""

    def __init__(self, port: int, wait_s: float = 10.0):
        from websockets.sync.client import connect

        self.stack = contextlib.ExitStack()
        deadline = time.monotonic() + wait_s
        while True:
            try:
                self.ws = self.stack.enter_context(connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS))
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}
        self._decoders: dict[str, object] = {}
        self.receive(0.5)

    def receive(self, timeout: float):
        """The next data message as ``(topic, log time ns, decoded message, arrival perf_counter s)``
        (channel advertisements read on the way), or None after ``timeout`` s or once the server
        closed the connection."""
        from websockets.exceptions import ConnectionClosed

        try:
            m = self.ws.recv(timeout=timeout)
        except (TimeoutError, ConnectionClosed):
            return None
        arrived = time.perf_counter()
        if isinstance(m, str):
            for c in json.loads(m).get("channels", []):
                self.channels[c["topic"]] = c
            return self.receive(timeout)
        op, sub, ns = struct.unpack_from("<BIQ", m)
        if op != 1 or sub not in self.subs:
            return self.receive(timeout)
        topic = self.subs[sub]
        return topic, ns, self._decode(topic, m[13:]), arrived

    def _decode(self, topic: str, data: bytes):
        channel = self.channels[topic]
        if channel["encoding"] == "json":
            return json.loads(data)
        if topic not in self._decoders:
            from mcap.records import Schema
            from mcap_protobuf.decoder import DecoderFactory

            schema = Schema(id=1, name=channel["schemaName"], encoding="protobuf",
                            data=base64.b64decode(channel["schema"]))
            self._decoders[topic] = DecoderFactory().decoder_for("protobuf", schema)
        return self._decoders[topic](data)

    def subscribe(self, *topics: str, wait_s: float = 5.0) -> None:
        """Subscribe to ``topics`` (waiting for them to be advertised)."""
        deadline = time.monotonic() + wait_s
        while not set(topics) <= set(self.channels) and time.monotonic() < deadline:
            self.receive(0.2)
        subs = []
        for topic in topics:
            sid = len(self.subs)
            self.subs[sid] = topic
            subs.append({"id": sid, "channelId": self.channels[topic]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, timeout: float = 1.0, quiet: float = 0.2) -> list:
        """Every message until none came for ``quiet`` s (the first may take ``timeout`` s)."""
        out = []
        while (m := self.receive(timeout)) is not None:
            out.append(m)
            timeout = quiet
        return out

    def close(self) -> None:
        self.stack.close()
