"""The whole stack for integration tests: a router and the five services on their own port.

Every process is started through grasp_ops.launch (the launcher grasp-stack uses too) and
stopped by its own pid; a frozen one is resumed first so that it can be stopped.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.messages import (
    GraspRequest,
    GraspResult,
    ResetRequest,
    RobotDescription,
    RobotState,
    SceneReply,
    StateRequest,
    TruthReply,
)
from grasp_ops.launch import Proc, start_router, start_service
from grasp_runtime.client import call_retry
from grasp_runtime.config import make_config

PY = sys.executable
PICK_TIMEOUT = 60


class LocalStack:
    """Router, sim, detector replica(s), angle and planner, with a client session on them."""

    def __init__(
        self,
        tmp,
        pace: str = "fast",
        detector: str = "faster-rcnn",
        detectors: int = 1,
        secure: str | None = None,
        sim_rate: float = 5,
    ) -> None:
        self.tmp = str(tmp)
        self.model = detector
        self.secure = secure  # a `grasp certs` directory: every process in secure mode
        self.endpoint, self.router = start_router(os.path.join(self.tmp, "router.log"), secure)
        self.sim = self._start("grasp_sim.main", "sim", ["--rate", str(sim_rate), "--pace", pace])
        self.detectors = [self.start_detector() for _ in range(detectors)]
        self.angle = self._start("grasp_angle.main", "angle", [])
        self.planner = self._start("grasp_planner.main", "planner", ["--detect-timeout", "3"])
        self.session = self.open()
        self.wait_detectors(len(self.detectors))

    def _start(self, module: str, name: str, args: list[str]) -> Proc:
        return start_service(module, self.endpoint, name, args, self.tmp, secure=self.secure)

    def open(self, identity: str | None = None, secure: str | None = None) -> zenoh.Session:
        """A client session on the stack's router (secure mode: as ``identity``)."""
        conf = make_config(
            connect=[self.endpoint],
            connect_timeout=10,
            secure=secure or self.secure,
            identity=identity,
        )
        return zenoh.open(conf)

    def wait_detectors(self, n: int, timeout: float = 60) -> None:
        """start_service returns once *an* instance is up: wait for all ``n`` tokens."""
        deadline = time.monotonic() + timeout
        while len(list(self.session.liveliness().get(keys.alive("detector"), timeout=1))) < n:
            assert time.monotonic() < deadline, f"the {n} detector replicas did not all come up"
            time.sleep(0.2)

    def start_detector(self, model: str | None = None, extra: list[str] | None = None) -> Proc:
        args = ["--model", model or self.model, *(extra or [])]
        return self._start("grasp_detector.main", "detector", args)

    @property
    def detector(self) -> Proc:
        return self.detectors[0]

    @detector.setter
    def detector(self, proc: Proc) -> None:
        self.detectors[0] = proc

    def procs(self) -> list[Proc]:
        return [self.planner, self.angle, *self.detectors, self.sim, self.router]

    def close(self) -> None:
        self.session.close()
        for p in self.procs():
            if p.alive():
                os.kill(p.pid, signal.SIGCONT)
            p.stop()

    def reset(self, seed: int, gripper: str | None = None, **kw) -> SceneReply:
        return call_retry(
            self.session,
            keys.SIM_RESET,
            ResetRequest(seed=seed, gripper=gripper, **kw),
            SceneReply,
            timeout=10,
        )

    def pick(self, obj: str, **kw) -> GraspResult:
        return call_retry(
            self.session,
            keys.PLANNER_GRASP,
            GraspRequest(object=obj, **kw),
            GraspResult,
            timeout=PICK_TIMEOUT,
        )

    def arm_q(self) -> np.ndarray:
        return np.array(call_retry(self.session, keys.SIM_STATE, StateRequest(), RobotState).q)

    def lifted(self, obj: str) -> float:
        desc = call_retry(self.session, keys.SIM_ROBOT, None, RobotDescription)
        truth = call_retry(self.session, keys.SIM_TRUTH, None, TruthReply)
        z = next(o.position[2] for o in truth.objects if o.name == obj)
        return z - desc.object(obj).rest_z

    def _secure_flag(self) -> list[str]:
        return ["--secure", self.secure] if self.secure else []

    def cli(self, *args: str) -> subprocess.Popen:
        return subprocess.Popen(
            [
                PY,
                "-m",
                "grasp_operator",
                "-e",
                self.endpoint,
                *self._secure_flag(),
                "--json",
                *args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
