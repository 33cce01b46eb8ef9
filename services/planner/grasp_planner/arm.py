"""One pick, one arm: the sim instance a pick is bound to, chosen once, before any motion.

Every call of a pick (state, robot, reset, capture, execute, gripper, stop) goes to the one
sim instance found at its start, by that instance's own key; heartbeats name the motion id,
which only that sim was sent. When more than one sim holds a liveliness token the pick is
refused before anything moves: the planner cannot tell which arm the operator means, and
the calls of one pick must never go to two arms. The sims are looked up anew at every pick,
so a sim that replaced a dead one is picked up by the next pick.
"""

from __future__ import annotations

import time

from grasp_bus.errors import BusError, ErrorCode, Reason
from grasp_runtime.presence import Presence

FIND_S = 1.0  # how long a pick waits for a sim's token (routes settling, a sim restarting)


def bind_arm(presence: Presence, wait: float = FIND_S) -> str:
    """The one sim instance on the bus, asked of the router now; BusError if none or several.

    Several sims: ``failed`` (not ``busy``: waiting does not help, a person must stop all but
    one), naming every instance. None: ``no_reply`` with reason ``nobody``.
    """
    deadline = time.monotonic() + wait
    while True:
        sims = presence.refresh("sim")
        if sims or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    if len(sims) > 1:
        raise BusError(
            ErrorCode.FAILED,
            f"{len(sims)} sims are on the bus (instances {', '.join(sims)}): one pick drives "
            "one arm, and the planner cannot tell which one is meant, so nothing moved; stop "
            "all but one (`grasp status` lists them)",
            service="grasp-sim",
        )
    if not sims:
        raise BusError(
            ErrorCode.NO_REPLY,
            "no grasp-sim is on the bus (no liveliness token; is it running?)",
            service="grasp-sim",
            reason=Reason.NOBODY,
        )
    return sims[0]
