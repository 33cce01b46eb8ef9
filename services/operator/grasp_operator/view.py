"""``grasp view``: the live bus for Foxglove, over its WebSocket protocol (foxglove-sdk).

The same channels as a recording (grasp_operator.record.Views): the exact payloads per key
(msgpack, schema ``grasp.v3.<Type>``) and the Foxglove views in the SDK's typed schemas
(/camera, /detections, /joints, /tf, /log, /liveliness). Only the sink differs: the views'
foxglove Context goes to a WebSocket server instead of an MCAP file. Open Foxglove, "Open
connection", ws://127.0.0.1:8765. Binds 127.0.0.1 unless ``--host`` says otherwise.
"""

from __future__ import annotations

import argparse

import foxglove
import zenoh

from grasp_operator.record import Views


def view(session: zenoh.Session, args: argparse.Namespace) -> dict:
    """Serve the bus to Foxglove until Ctrl-C / SIGTERM (or ``--seconds``)."""
    live = Views()
    server = foxglove.start_server(
        name="zgrasp", host=args.host, port=args.port, context=live.context
    )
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
