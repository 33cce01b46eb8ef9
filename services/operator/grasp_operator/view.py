"""``grasp view``: the live bus for Foxglove, over its WebSocket protocol (foxglove-sdk).

The same channels as a recording (grasp_operator.record.Views): the exact payloads per key
(msgpack, schema ``grasp.v3.<Type>``) and the Foxglove views (/camera, /detections,
/joints, /log, /liveliness). Open Foxglove, "Open connection", ws://127.0.0.1:8765.
Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse
import json

import zenoh

from grasp_operator.record import Views


class LiveView(Views):
    """Views whose messages go to a Foxglove WebSocket server's channels."""

    def __init__(self) -> None:
        super().__init__()
        self._channels: dict[str, object] = {}

    def _channel(self, topic: str, schema: str, encoding: str, data: bytes, msg_enc: str):
        import foxglove

        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=schema, encoding=encoding, data=data),
                message_encoding=msg_enc,
            )
        return ch

    def write_raw(self, key: str, typ: str, data: bytes, t_ns: int) -> None:
        """The exact bus payload on its key's channel."""
        with self._lock:
            ch = self._channel(key, f"grasp.v3.{typ}", "", b"", "msgpack")
            self.counts[key] = self.counts.get(key, 0) + 1
        ch.log(data, log_time=t_ns)

    def write_json(self, topic: str, schema: str, msg: dict, t_ns: int) -> None:
        """A Foxglove-schema message, JSON-encoded."""
        with self._lock:
            ch = self._channel(topic, schema, "jsonschema", self.json_schema(schema), "json")
            self.counts[topic] = self.counts.get(topic, 0) + 1
        ch.log(json.dumps(msg).encode(), log_time=t_ns)


def view(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Serve the bus to Foxglove until Ctrl-C / SIGTERM (or ``--seconds``)."""
    import foxglove

    server = foxglove.start_server(name="zgrasp", host=args.host, port=args.port)
    live = LiveView()
    live.use_description(session)
    try:
        live.run(session, args.seconds, f"grasp view: ws://{args.host}:{server.port} (Foxglove)")
    finally:
        server.stop()
    return {"served": f"ws://{args.host}:{server.port}", "messages": live.counts}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``view`` subcommand."""
    v = sub.add_parser("view", help="serve the live bus to Foxglove (WebSocket, port 8765)")
    v.add_argument("--port", type=int, default=8765)
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    v.add_argument("--seconds", type=float, default=None, help="stop after S seconds")
