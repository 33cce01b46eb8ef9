"""The console in a real browser (headless Chromium via Selenium) against a real stack.

The stack streams at its default 15 Hz in real time; the console is `grasp console`, a real
process. Checked in the page itself: frames arrive and change, the health of each service,
a pick started with its button ends with success shown (frame rate measured while it runs),
a bad seed shows its error, and the detector killed mid-pick shows an error within the time
the CLI would report it. A screenshot goes to out/console.png.
"""

import os
import shutil
import signal
import sys
import time
from pathlib import Path

import pytest
from selenium import webdriver
from selenium.webdriver.chrome.service import Service as ChromeService
from selenium.webdriver.common.by import By
from stacks import LocalStack

from grasp_ops.launch import Proc, free_port, wait_port

ROOT = Path(__file__).parents[1]
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = LocalStack(tmp_path_factory.mktemp("console"), pace="realtime", sim_rate=15)
    yield s
    s.close()


@pytest.fixture(scope="module")
def console(stack, tmp_path_factory):
    port = free_port()
    tmp = tmp_path_factory.mktemp("console-data")
    proc = Proc(
        [
            sys.executable,
            "-m",
            "grasp_operator",
            "-e",
            stack.endpoint,
            "console",
            "--port",
            str(port),
            "--data-dir",
            str(tmp),
        ],
        log_path=str(tmp / "console.log"),
    )
    wait_port(port, timeout=30)
    yield f"http://127.0.0.1:{port}/", proc
    proc.stop()


@pytest.fixture(scope="module")
def browser():
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1280,900",
    ):
        opts.add_argument(a)
    os.environ.setdefault("SE_OFFLINE", "true")  # never let Selenium Manager download anything
    d = webdriver.Chrome(options=opts, service=ChromeService(executable_path=CHROMEDRIVER))
    yield d
    d.quit()


def js(d, expr):
    return d.execute_script(f"return {expr};")


def wait_for(d, expr, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = js(d, expr)
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(
        f"{what} not seen within {timeout} s; errors: {js(d, 'window.zgrasp.errors')}"
    )


def test_the_page_shows_live_frames_and_health(console, browser):
    url, _ = console
    browser.get(url)
    wait_for(browser, "window.zgrasp.firstFrameAt !== null", 10, "a first frame")
    first = js(browser, "window.zgrasp.firstFrameAt")
    assert first <= 2000, f"page load to first frame took {first:.0f} ms"
    print(f"console: page load to first frame {first:.0f} ms")
    # a second viewer on the same console gets frames too
    browser.execute_script(
        "window.ws2 = 0; const w = new WebSocket(`ws://${location.host}/ws`);"
        "w.binaryType = 'arraybuffer';"
        "w.onmessage = (m) => { if (typeof m.data !== 'string') window.ws2 += 1; };"
    )
    src1 = js(browser, "document.getElementById('view').src")
    n1 = js(browser, "window.zgrasp.frames")
    time.sleep(1.5)
    assert js(browser, "window.ws2") >= 10, "a second viewer got too few frames"
    assert (
        js(browser, "window.zgrasp.frames") > n1
        and js(browser, "document.getElementById('view').src") != src1
    )
    assert js(browser, "window.zgrasp.shown") > 0 and js(browser, "window.zgrasp.size") == 448
    wait_for(browser, "document.getElementById('health-planner')", 10, "the health pills")
    for svc in ("sim", "detector", "angle", "planner"):  # read in the page: it re-renders
        pill = f"document.getElementById('health-{svc}')"
        wait_for(
            browser, f"{pill} && {pill}.innerText.trim() === '{svc}: alive'", 5, f"{svc} alive"
        )
    wait_for(browser, "document.getElementById('joints').rows.length === 4", 5, "joint values")


def test_a_pick_from_its_button_ends_with_success_shown(stack, console, browser):
    stack.reset(5100)
    time.sleep(0.5)
    btn = browser.find_element(By.ID, "pick-toroid")
    wait_for(browser, "!document.getElementById('pick-toroid').disabled", 5, "an enabled button")
    n0, t0 = js(browser, "window.zgrasp.shown"), time.monotonic()
    btn.click()
    wait_for(browser, "window.zgrasp.lastResult !== null", 60, "the pick's result")
    fps = (js(browser, "window.zgrasp.shown") - n0) / (time.monotonic() - t0)
    res = js(browser, "window.zgrasp.lastResult")
    assert res["success"], res
    assert "success" in browser.find_element(By.ID, "result").text
    stages = [
        li.get_attribute("data-stage")
        for li in browser.find_elements(By.CSS_SELECTOR, "#stages li")
    ]
    assert stages[:3] == ["describe", "observe", "detect"] and "lift" in stages
    # the page keeps showing frames while the arm moves: at least the paper's 5 fps (the
    # rate itself, about 10-15 fps here, is a benchmark figure; a loaded 2-core machine once
    # showed 8.6 against an earlier floor of 10)
    assert fps >= 5, f"{fps:.1f} frames/s on the page during the pick"
    print(f"console fps during a pick: {fps:.1f}")
    out = ROOT / "out"
    out.mkdir(exist_ok=True)
    browser.save_screenshot(str(out / "console.png"))


def test_a_bad_seed_shows_its_error(console, browser):
    seed = browser.find_element(By.ID, "seed")
    seed.clear()
    seed.send_keys("-5")
    wait_for(browser, "!document.getElementById('reset').disabled", 10, "an enabled reset")
    browser.find_element(By.ID, "reset").click()
    err = wait_for(browser, "window.zgrasp.errors.find(e => e.action === 'reset')", 10, "the error")
    assert err["code"] == "bad_request" and "seed must be" in err["message"]
    assert "seed must be" in browser.find_element(By.ID, "errors").text


def test_the_detector_killed_mid_pick_shows_an_error(stack, console, browser):
    stack.reset(5200)
    browser.execute_script("window.zgrasp.lastResult = null;")
    wait_for(browser, "!document.getElementById('pick-cylinder').disabled", 10, "an enabled button")
    browser.find_element(By.ID, "pick-cylinder").click()
    wait_for(browser, "document.querySelector('#stages li[data-stage=\"observe\"]')", 20, "observe")
    os.kill(stack.detector.pid, signal.SIGKILL)
    killed = time.monotonic()
    res = wait_for(browser, "window.zgrasp.lastResult", 30, "the failed pick")
    shown = time.monotonic() - killed
    assert res["success"] is False, res
    text = browser.find_element(By.ID, "result").text
    assert "failed" in text and "detector" in text, text
    assert shown < 10, f"the error took {shown:.1f} s to show"
    wait_for(
        browser,
        "document.getElementById('health-detector').textContent.includes('absent')",
        10,
        "the detector shown absent",
    )
    stack.detector = stack.start_detector()
