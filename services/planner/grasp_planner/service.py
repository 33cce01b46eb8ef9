"""grasp-planner on the bus: grasp/planner/v3/grasp runs one whole pick and replies a GraspResult.

One arm does one pick at a time: a request while a pick runs gets a ``busy`` error reply at
once (no queue, so an operator never waits behind work they cannot see). A pick that fails
is still a normal reply (success false, the stage that failed, the error); only a request the
planner cannot take (bad payload, busy) is an error reply.
"""

from __future__ import annotations

import uuid

import zenoh

from grasp_bus import keys, limits
from grasp_bus.messages import GraspRequest, GraspResult
from grasp_planner.pick import Picker, Timeouts
from grasp_runtime.server import Handler, Service


class PlannerService:
    """The planner's queryable around a Picker."""

    def __init__(
        self, session: zenoh.Session, timeouts: Timeouts | None = None, speed: float = 1.0
    ) -> None:
        instance = uuid.uuid4().hex[:12]
        # the planner's own token owns every motion it sends (grasp_runtime.motion)
        self.picker = Picker(session, keys.alive("planner", instance), timeouts, speed)
        self.service = Service(
            session,
            "planner",
            {
                "grasp": Handler(
                    GraspRequest,
                    self.on_grasp,
                    max_payload=limits.request_limit("planner", "grasp"),
                ),
            },
            instance=instance,
        )

    def on_grasp(self, req: GraspRequest) -> GraspResult:
        """Run the pick."""
        return self.picker.pick(req)

    def close(self) -> None:
        """Stop serving."""
        self.service.close()
        self.picker.motion.close()
