"""The local stack and the operator CLI as a user runs them: real processes, real router."""

import json
import os
import re
import signal
import subprocess
import sys
import time

import cv2
import pytest

from grasp_ops.testing import free_port

PY = sys.executable


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers kill(0): look at its state
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _grasp(*args, endpoint, timeout=60):
    return subprocess.run(
        [PY, "-m", "grasp_operator", "-e", endpoint, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_cli_without_router_answers_within_3_s_naming_the_endpoint_and_what_to_start():
    """First contact: nothing listens on the port; the default answer comes within 3 s."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    r = _grasp("status", endpoint=endpoint)
    took = time.monotonic() - t0
    assert r.returncode == 3, r.stderr
    assert took < 3.0, f"took {took:.2f} s"
    assert "cannot reach the zenoh router" in r.stderr and endpoint in r.stderr
    assert "grasp-stack" in r.stderr and "docker compose up" in r.stderr
    assert "orchestrator.rs" not in r.stderr and "Unable to connect" not in r.stderr
    v = _grasp("-v", "status", endpoint=endpoint)  # zenoh's own text, for those who ask
    assert v.returncode == 3 and "Unable to connect" in v.stderr and endpoint in v.stderr


def test_cli_usage_error_exits_2():
    r = _grasp("reset", "--seed", "x", endpoint="tcp/127.0.0.1:1")
    assert r.returncode == 2 and "invalid int value" in r.stderr


def test_stack_then_runs_cli_and_leaves_no_process(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out = tmp_path / "frame.png"
    cmd = (
        f"{PY} -m grasp_operator --json status --need sim > {tmp_path}/status.json && "
        f"{PY} -m grasp_operator reset --seed 4 --gripper three && "
        f"{PY} -m grasp_operator snapshot {out}"
    )
    r = subprocess.run(
        [PY, "-m", "grasp_ops.stack", "-l", endpoint, "--services", "sim", "--then", cmd],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    status = json.loads((tmp_path / "status.json").read_text())
    assert status["ok"] and status["sim"]["alive"]
    img = cv2.imread(str(out))
    assert img is not None and img.shape == (672, 672, 3) and img.std() > 5  # 3x, annotated
    pids = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", r.stderr)]
    assert len(pids) == 2
    assert not any(_pid_alive(p) for p in pids)


def test_stack_stops_everything_on_sigterm(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log = open(tmp_path / "stack.log", "w+")  # noqa: SIM115 (closed in finally)
    proc = subprocess.Popen(
        [PY, "-m", "grasp_ops.stack", "-l", endpoint, "--services", "sim"],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        text = ""
        while "stack ready" not in text:
            assert time.monotonic() < deadline, text[-2000:]
            assert proc.poll() is None, text[-2000:]
            time.sleep(0.2)
            text = (tmp_path / "stack.log").read_text()
        pids = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", text)]
        assert len(pids) == 2 and all(_pid_alive(p) for p in pids)
        r = _grasp("status", "--need", "sim", endpoint=endpoint)
        assert r.returncode == 0 and "alive" in r.stdout
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        assert not any(_pid_alive(p) for p in pids)
        r = _grasp("--timeout", "1", "status", endpoint=endpoint)
        assert r.returncode == 3
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()


@pytest.mark.parametrize("args,code,text", [(["--gripper", "five"], 2, "invalid choice")])
def test_cli_rejects_bad_gripper(args, code, text):
    r = _grasp("reset", "--seed", "1", *args, endpoint="tcp/127.0.0.1:1")
    assert r.returncode == code and text in r.stderr


def _wait_log(path, pattern, count, proc, timeout=60):
    deadline = time.monotonic() + timeout
    while True:
        text = path.read_text()
        found = re.findall(pattern, text)
        if len(found) >= count:
            return found, text
        assert proc.poll() is None, text[-3000:]
        assert time.monotonic() < deadline, f"no {count}x {pattern!r}:\n{text[-3000:]}"
        time.sleep(0.2)


def _status_ok(endpoint, timeout=30):
    deadline = time.monotonic() + timeout
    while True:
        r = _grasp("--json", "status", "--need", "sim", endpoint=endpoint, timeout=30)
        if r.returncode == 0:
            return json.loads(r.stdout)
        assert time.monotonic() < deadline, r.stdout + r.stderr
        time.sleep(0.5)


def test_stack_heals_a_crash_a_hang_and_a_dead_router(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    path = tmp_path / "stack.log"
    log = open(path, "w+")  # noqa: SIM115 (closed in finally)
    proc = subprocess.Popen(
        [PY, "-m", "grasp_ops.stack", "-l", endpoint, "--services", "sim", "--hung-after", "3"],
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    pids = []
    try:
        _wait_log(path, r"stack ready", 1, proc, timeout=120)
        sims, _ = _wait_log(path, r"started sim \(pid (\d+)\)", 1, proc)
        pids += [int(p) for p in sims]
        os.kill(pids[0], signal.SIGKILL)  # a crash: restarted with backoff
        sims, text = _wait_log(path, r"started sim \(pid (\d+)\)", 2, proc)
        assert "exited with code -9; restart 1/5" in text
        first = _status_ok(endpoint)
        pids.append(int(sims[1]))
        _wait_log(path, rf"sim \(pid {pids[1]}\) healthy", 1, proc)  # the stack watches it
        os.kill(pids[1], signal.SIGSTOP)  # a hang: killed and restarted
        sims, text = _wait_log(path, r"started sim \(pid (\d+)\)", 3, proc)
        assert f"sim (pid {pids[1]}) hung: no health answer" in text
        pids.append(int(sims[2]))
        second = _status_ok(endpoint)
        assert (
            second["sim"]["instances"][0]["pid"] == pids[2] != first["sim"]["instances"][0]["pid"]
        )
        _wait_log(path, rf"sim \(pid {pids[2]}\) healthy", 1, proc)
        routers, _ = _wait_log(path, r"started router \(pid (\d+)\)", 1, proc)
        os.kill(int(routers[0]), signal.SIGKILL)  # the router: restarted; the sim rejoins
        pids.append(int(routers[0]))
        _wait_log(path, r"started router \(pid (\d+)\)", 2, proc)
        third = _status_ok(endpoint)
        assert third["sim"]["instances"][0]["pid"] == pids[2], "the sim was restarted needlessly"
        assert proc.poll() is None, "the stack stopped instead of healing"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
        found, text = _wait_log(
            path, r"started \w+ \(pid (\d+)\)", 1, proc=subprocess.Popen(["true"])
        )
        assert not any(_pid_alive(int(p)) for p in found), text[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        started = [int(p) for p in re.findall(r"started \w+ \(pid (\d+)\)", path.read_text())]
        for p in set(pids + started):
            if _pid_alive(p):
                os.kill(p, signal.SIGKILL)
        log.close()


def test_every_service_exits_within_2_s_of_sigterm_even_without_its_router(tmp_path):
    from grasp_ops.testing import start_router, start_service

    endpoint, router = start_router(str(tmp_path / "router.log"))
    specs = [
        ("grasp_sim.main", "sim", ["--rate", "10"]),
        ("grasp_detector.main", "detector", ["--stream"]),  # busy on every frame
        ("grasp_angle.main", "angle", []),
        ("grasp_planner.main", "planner", []),
    ]
    procs = [start_service(m, endpoint, n, a, str(tmp_path)) for m, n, a in specs]
    try:
        took = {}
        for (_, name, _), p in zip(specs[:2], procs[:2], strict=True):  # router up
            t = time.monotonic()
            p.proc.send_signal(signal.SIGTERM)
            assert p.proc.wait(timeout=10) == 0
            took[name] = time.monotonic() - t
        router.stop()  # the others now have no router: their session close would block
        for (_, name, _), p in zip(specs[2:], procs[2:], strict=True):
            t = time.monotonic()
            p.proc.send_signal(signal.SIGTERM)
            assert p.proc.wait(timeout=10) == 0
            took[name] = time.monotonic() - t
        assert all(v < 2.0 for v in took.values()), took
    finally:
        for p in procs:
            p.stop()
        router.stop()
