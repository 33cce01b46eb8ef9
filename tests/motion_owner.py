"""A motion owner as its own process, for fault tests: it sends one long leased trajectory.

``python tests/motion_owner.py ENDPOINT SECONDS`` moves the shoulder by 0.6 rad over SECONDS
(the sim paced in real time) and prints the outcome; tests kill or freeze it mid-motion.
"""

import sys

import numpy as np
import zenoh

from grasp_bus import keys
from grasp_bus.errors import BusError
from grasp_bus.messages import CaptureRequest, ExecuteRequest, Frame, RobotDescription
from grasp_robotics.kinematics import min_jerk
from grasp_runtime.client import call_retry
from grasp_runtime.config import make_config
from grasp_runtime.motion import MotionCaller
from grasp_runtime.presence import declare_client_token


def main() -> int:
    endpoint, seconds = sys.argv[1], float(sys.argv[2])
    with zenoh.open(make_config(connect=[endpoint], connect_timeout=10)) as s:
        token, owner = declare_client_token(s, "operator")
        desc = call_retry(s, keys.SIM_ROBOT, None, RobotDescription, timeout=10)
        q0 = np.array(call_retry(s, keys.SIM_CAPTURE, CaptureRequest(), Frame, timeout=10).arm_q)
        q1 = q0.copy()
        q1[0] += 0.6 if q0[0] < 0 else -0.6
        t = np.arange(0, seconds + 1e-9, desc.control_dt)
        req = ExecuteRequest(points=min_jerk(q0, q1, t, seconds).tolist(), dt=desc.control_dt)
        mover = MotionCaller(s, owner)
        print("START", flush=True)
        try:
            rep = mover.execute(req, seconds + 10)
            print("DONE", rep.final_q, flush=True)
        except BusError as err:
            print("FAILED", err.code, err.message, flush=True)
            return 1
        finally:
            token.undeclare()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
