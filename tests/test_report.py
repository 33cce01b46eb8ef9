"""grasp report --quick: the page with the paper's numbers beside ours, each naming its command."""

import json
import subprocess
import sys


def test_quick_report_puts_the_paper_beside_our_measurements(tmp_path):
    out = tmp_path / "report"
    r = subprocess.run(
        [sys.executable, "-m", "grasp_operator", "report", "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    page = (out / "report.md").read_text()
    for paper, ours in (
        ("| Classification accuracy | 100% |", "python -m grasp_detector_train.evaluate"),
        ("| Angle mean abs. error (RGB net) | 0.769 deg |", "python -m grasp_angle.evaluate"),
        ("| Detection speed | 5 fps (GTX 960M) |", "fps ("),
        ("| Pick success (all objects and grippers) |", "bench pick"),
    ):
        row = next(line for line in page.splitlines() if line.startswith(paper))
        assert ours in row, row
    assert "Quick run" in page
    for fig in ("angle_boxplot.png", "confusion_faster-rcnn.png"):
        assert (out / fig).stat().st_size > 1000 and f"]({fig})" in page

    # read back from JSON (as the committed report is made): each row names the command given
    # for its file, and the fault matrix is summarised, not dumped
    saved = json.loads((out / "report.json").read_text())
    args = [sys.executable, "-m", "grasp_operator", "report", "--out", str(tmp_path / "again")]
    # one miss in 1,853 objects must show, not round to 100.0 %
    saved["detector"]["recall_by_truncation"] = {"cut_0_25": {"objects": 1853, "recall": 0.9995}}
    for name in ("detector", "angle", "pick", "bus"):
        (tmp_path / f"{name}.json").write_text(json.dumps(saved[name]))
        args += [f"--{name}-json", str(tmp_path / f"{name}.json"), f"--{name}-cmd", f"cmd-{name}"]
    case = {
        "target": "sim",
        "signal": "KILL",
        "pick_success": False,
        "motion_after_return_rad": 0.0,
    }
    faults = {
        "ok": True,
        "cases": [case, case | {"target": "router", "signal": "STOP"}],
        "max_return_s": 4.8,
        "max_motion_after_return_rad": 0.0,
        "next_pick_ok_all": True,
        "replicas": {"picks": 10, "succeeded": 10},
    }
    (tmp_path / "faults.json").write_text(json.dumps(faults))
    args += ["--faults-json", str(tmp_path / "faults.json")]
    r = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    page = (tmp_path / "again" / "report.md").read_text()
    row = next(line for line in page.splitlines() if line.startswith("| Classification accuracy"))
    assert row.endswith("`cmd-detector` |"), row
    row = next(line for line in page.splitlines() if line.startswith("| Recall by how much"))
    assert "0-25% cut: 99.95% (1852 of 1853)" in row, row
    row = next(line for line in page.splitlines() if line.startswith("| Faults survived"))
    assert "ok: 2 faults (KILL sim, STOP router); 2/2 reported failure" in row, row
    assert "arm moved 0.0 rad after the return" in row and "replicas 10/10" in row, row
    assert f"read from {tmp_path / 'faults.json'}" in row
    assert "from the JSON the commands in the table printed" in page
