"""A service process whose handlers never answer in time: a test kills it mid-call.

Usage: python slow_server.py ENDPOINT SERVICE. Serves ``gripper`` (a motion: never retried)
and ``estimate`` (idempotent) on SERVICE, each sleeping 60 s; prints "ready" once serving and
"busy" when a query arrives.
"""

import sys
import time

import zenoh

from grasp_bus.messages import GripperReply, GripperRequest
from grasp_runtime.config import make_config
from grasp_runtime.server import Handler, Service


def _slow(req: GripperRequest) -> GripperReply:
    print("busy", flush=True)  # the test kills this process once it reads this
    time.sleep(60)
    return GripperReply(command=req.command, opening=0.0)


def main() -> None:
    endpoint, name = sys.argv[1:3]
    with zenoh.open(make_config(connect=[endpoint])) as s:
        handlers = {r: Handler(GripperRequest, _slow) for r in ("gripper", "estimate")}
        Service(s, name, handlers)
        print("ready", flush=True)
        while True:
            time.sleep(1)


if __name__ == "__main__":
    main()
