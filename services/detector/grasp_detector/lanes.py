"""Two lanes into the model: the arm's detect queries first, everyone else's bounded.

The planner asks on ``detect-priority`` (only the planner identity may, on a secure bus),
everyone else on ``detect``. Of the ``slots`` inferences that may run at once, shared queries
use at most ``slots - 1`` (all of them when there is one slot): one stays free for the arm,
so a planner's query never waits behind a flood, and a waiting priority query goes before
every waiting shared one. At most ``max_waiting`` shared queries wait; one more is answered
``busy`` at once, so a flood costs a bounded queue and cheap refusals, never a backlog that
the planner's queries (in the same worker pool) would have to wait through.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from grasp_bus.errors import BusError, ErrorCode

MAX_WAITING = 4


class Lanes:
    """The inference slots of one detector, shared by a priority and a shared lane."""

    def __init__(self, slots: int, max_waiting: int = MAX_WAITING) -> None:
        if slots < 1 or max_waiting < 0:
            raise ValueError(f"slots must be >= 1 and max_waiting >= 0, got {slots}, {max_waiting}")
        self.slots = slots
        self.shared_slots = max(1, slots - 1)
        self.max_waiting = max_waiting
        self._cond = threading.Condition()
        self._running = {True: 0, False: 0}  # priority -> inferences running now
        self._waiting = {True: 0, False: 0}
        self.refused = 0

    def _free(self, priority: bool) -> bool:
        running = self._running[True] + self._running[False]
        if priority:
            return running < self.slots
        return (
            not self._waiting[True]
            and running < self.slots
            and self._running[False] < self.shared_slots
        )

    @contextmanager
    def slot(self, priority: bool) -> Iterator[None]:
        """Hold one inference slot for the block; BusError(busy) if the shared lane is full."""
        with self._cond:
            if not priority and not self._free(False) and self._waiting[False] >= self.max_waiting:
                self.refused += 1
                raise BusError(
                    ErrorCode.BUSY,
                    f"the detector is saturated: {self._waiting[False]} detect queries already "
                    f"wait for its {self.shared_slots} shared inference slot(s); try again "
                    "later (the arm's own queries keep their slot)",
                    service="grasp-detector",
                )
            self._waiting[priority] += 1
            try:
                while not self._free(priority):
                    self._cond.wait()
            finally:
                self._waiting[priority] -= 1
            self._running[priority] += 1
        try:
            yield
        finally:
            with self._cond:
                self._running[priority] -= 1
                self._cond.notify_all()

    def threads(self) -> int:
        """Worker threads the service needs so a priority query is never queued behind waiters."""
        return self.slots + self.max_waiting + 2
