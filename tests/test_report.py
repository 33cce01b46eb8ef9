"""grasp report --quick: the page with the paper's numbers beside ours, each naming its command."""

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
        ("| Classification accuracy | 100% |", "python -m grasp_detector.evaluate"),
        ("| Angle mean abs. error (RGB net) | 0.769 deg |", "python -m grasp_angle.evaluate"),
        ("| Detection speed | 5 fps (GTX 960M) |", "fps ("),
        ("| Pick success (all objects and grippers) |", "bench pick"),
    ):
        row = next(line for line in page.splitlines() if line.startswith(paper))
        assert ours in row, row
    assert "Quick run" in page
    for fig in ("angle_boxplot.png", "confusion_faster-rcnn.png"):
        assert (out / fig).stat().st_size > 1000 and f"]({fig})" in page
