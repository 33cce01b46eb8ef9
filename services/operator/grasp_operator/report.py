"""``grasp report [--quick] --out DIR``: the paper's table beside ours, measured the same way.

It runs the evaluations and benchmarks (or reads their JSON, ``--detector-json`` etc.) and
writes DIR/report.md with its figures: classification and box AP on fresh sim scenes, the
angle error with its inlier range and outliers (the paper's figure 6 as a boxplot), detection
speed, pick success per object and gripper, and rows the paper lacks (false positives on
unknown objects, latency over the bus, faults survived). Every number on the page names the
command that measured it. ``--quick`` uses small sample sizes (for CI; the figures are then
rough, and the page says so).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

PAPER = {  # Jiménez-Moreno et al., IJECE 2020 (../shared/seed)
    "classification": "100%",
    "box_ap": "> 97%",
    "angle_mae": "0.769 deg",
    "speed": "5 fps (GTX 960M)",
    "picks": "successful grasps in V-REP (no rate given)",
}
MEASUREMENTS = ("detector", "angle", "pick", "bus", "faults")  # each can be read: --NAME-json
SIZES = {  # (quick, full)
    "det_n": (20, 300),
    "det_distractors": (10, 100),
    "det_hard": (5, 100),  # scenes of each hard case (grasp_sim.hard)
    "angle_n": (100, 1000),
    "episodes": (2, 100),
    "bench_s": (3, 10),
}


def _run(cmd: list[str], timeout: float) -> dict:
    """Run a command that prints JSON last; its JSON, or an error naming the command."""
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    lines = [ln for ln in p.stdout.strip().splitlines() if ln.startswith("{")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"`{' '.join(cmd)}` failed ({p.returncode}): {p.stderr[-800:]}")
    return json.loads(lines[-1])


def _measure(args: argparse.Namespace, out: Path) -> dict[str, tuple[dict, str]]:
    """Each measurement's JSON and the command that made it (or read it)."""
    k = 0 if args.quick else 1
    py = [sys.executable, "-m"]
    cmds = {
        "detector": py
        + [
            "grasp_detector_train.evaluate",
            "--n",
            str(SIZES["det_n"][k]),
            "--distractor-n",
            str(SIZES["det_distractors"][k]),
            "--hard-n",
            str(SIZES["det_hard"][k]),
            "--seed",
            "91000",
            "--out",
            str(out / "detector"),
            "--json",
        ],
        "angle": py
        + [
            "grasp_angle.evaluate",
            "--input",
            "all",
            "--n",
            str(SIZES["angle_n"][k]),
            "--seed",
            "92000",
            "--plot",
            str(out / "angle_boxplot.png"),
            "--json",
        ],
        "pick": py
        + [
            "grasp_operator",
            "--json",
            "bench",
            "pick",
            "--no-progress",
            "--seed",
            "93000",
            "--episodes-per-case",
            str(SIZES["episodes"][k]),
        ],
        "bus": py
        + [
            "grasp_detector_train.bench",
            "--json",
            "--seconds",
            str(SIZES["bench_s"][k]),
            "--iterations",
            "10",
        ],
    }
    given = {name: getattr(args, f"{name}_json") for name in MEASUREMENTS}
    res: dict[str, tuple[dict, str]] = {}
    for name, path in given.items():
        if path:
            res[name] = (
                json.loads(Path(path).read_text().strip().splitlines()[-1]),
                getattr(args, f"{name}_cmd") or f"read from {path}",
            )
        elif name in cmds:
            t0 = time.monotonic()
            print(f"grasp report: {name} ...", file=sys.stderr, flush=True)
            res[name] = (
                _run(cmds[name], timeout=3600),
                " ".join(c if c != sys.executable else "python" for c in cmds[name]),
            )
            print(f"grasp report: {name} done in {time.monotonic() - t0:.0f} s", file=sys.stderr)
    return res


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}%"


def _found(recall: float | None, n: int) -> str:
    """'99.95% (1852 of 1853)': a rounded 100.0% must not hide a miss."""
    if recall is None:
        return f"n/a of {n}"
    return f"{100 * recall:.2f}% ({round(recall * n)} of {n})"


def _speed_row(m: dict[str, tuple[dict, str]]) -> tuple[str, str, str, str]:
    """Detection speed: the detector bench's in-process figure (1 thread) when it ran.

    The bench times detect() alone; the evaluation's per-image time is the fallback.
    """
    det, cmd = m["detector"]
    ms = det.get("inference_ms_p50")
    if "bus" in m:
        bench, bench_cmd = m["bus"]
        one = bench.get("in_process", {}).get("threads_1", {}).get("ms_p50")
        if one:
            ms, cmd = one, bench_cmd
    text = f"{1000 / ms:.0f} fps ({ms} ms, 1 CPU thread)" if ms else "n/a"
    return ("Detection speed", PAPER["speed"], text, cmd)


def _table(m: dict[str, tuple[dict, str]]) -> list[str]:
    det, det_cmd = m["detector"]
    ang, ang_cmd = m["angle"]
    pick, pick_cmd = m["pick"]
    rgb = ang.get("rgb", ang) if isinstance(ang.get("rgb"), dict) else ang
    ap = det.get("ap50", {})
    rows = [
        (
            "Classification accuracy",
            PAPER["classification"],
            f"{_pct(det.get('classification_accuracy'))} ({det.get('objects')} objects)",
            det_cmd,
        ),
        (
            "Box AP@0.5 (cylinder / parallelepiped / toroid)",
            PAPER["box_ap"],
            " / ".join(_pct(ap.get(c)) for c in ("cylinder", "parallelepiped", "toroid")),
            det_cmd,
        ),
        (
            "Angle mean abs. error (RGB net)",
            PAPER["angle_mae"],
            f"{rgb.get('mae_deg')} deg; inliers {rgb.get('inlier_range_deg')} deg, "
            f"{rgb.get('outliers')} outliers of {rgb.get('n')}",
            ang_cmd,
        ),
        _speed_row(m),
        (
            "Pick success (all objects and grippers)",
            PAPER["picks"],
            f"{_pct(pick.get('success_rate'))} of {pick.get('episodes')} picks",
            pick_cmd,
        ),
    ]
    for case, rate in sorted(pick.get("by_case", {}).items()):
        rows.append((f"  pick {case}", "-", _pct(rate), pick_cmd))
    rows += _extra_rows(m)
    lines = ["| | paper | ours | measured by |", "| --- | --- | --- | --- |"]
    return lines + [f"| {a} | {b} | {c} | `{d}` |" for a, b, c, d in rows]


def _extra_rows(m: dict[str, tuple[dict, str]]) -> list[tuple[str, str, str, str]]:
    """Our rows the paper lacks: false positives, latency over the bus, faults survived."""
    det, det_cmd = m["detector"]
    rows = []
    rows.append(
        (
            "False positives per image, unknown objects (not in the paper)",
            "-",
            f"{det.get('false_positives_per_image')} on {det.get('distractor_images')} scenes",
            det_cmd,
        )
    )
    cuts = det.get("recall_by_truncation")
    if cuts:
        text = ", ".join(
            f"{k.removeprefix('cut_').replace('_', '-')}% cut: {_found(v['recall'], v['objects'])}"
            for k, v in cuts.items()
        )
        rows.append(
            ("Recall by how much the frame cuts an object (not in the paper)", "-", text, det_cmd)
        )
    hard = det.get("hard_cases")
    if hard:
        text = ", ".join(
            f"{c.replace('_', ' ')} {_pct(v['subject_accuracy'])}" for c, v in hard.items()
        )
        n = min(v["images"] for v in hard.values())
        rows.append(
            (
                "Hard cases: the subject found and labelled (not in the paper)",
                "-",
                f"{text} ({n} scenes each)",
                det_cmd,
            )
        )
    if "bus" in m:
        bus, bus_cmd = m["bus"]
        q = bus.get("query", {})
        rows.append(
            (
                "Detect over the bus, p50 / p99 (not in the paper)",
                "-",
                f"{q.get('latency_ms_p50')} / {q.get('latency_ms_p99')} ms",
                bus_cmd,
            )
        )
    if "faults" in m:
        f, f_cmd = m["faults"]
        rows.append(("Faults survived (not in the paper)", "-", _faults_summary(f), f_cmd))
    else:
        rows.append(
            (
                "Faults survived (not in the paper)",
                "-",
                "not run here",
                "grasp bench faults --json (then --faults-json FILE)",
            )
        )
    return rows


def _faults_summary(f: dict) -> str:
    """One line from `grasp bench faults --json`: what was done to what, and what the arm did."""
    cases = f.get("cases", [])
    if not cases:
        return json.dumps(f)[:200]
    what = sorted({f"{c['signal']} {c['target']}" for c in cases})
    failed = sum(not c.get("pick_success") for c in cases)
    net = f.get("netns", {}).get("cases", [])
    reps = f.get("replicas", {})
    parts = [
        f"{'ok' if f.get('ok') else 'NOT ok'}: {len(cases)} faults ({', '.join(what)})",
        f"{failed}/{len(cases)} reported failure",
        f"every CLI back within {f.get('max_return_s')} s",
        f"arm moved {f.get('max_motion_after_return_rad')} rad after the return",
        f"next pick ok: {f.get('next_pick_ok_all')}",
    ]
    if net:
        parts.append(f"{len(net)} links cut")
    if reps:
        parts.append(f"picks with detector replicas {reps.get('succeeded')}/{reps.get('picks')}")
    return "; ".join(parts)


def report(args: argparse.Namespace) -> dict:
    """Measure (or read), then write DIR/report.md and its figures."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    m = _measure(args, out)
    figs = []
    for f in m["detector"][0].get("figures", []):
        if Path(f).is_file():
            shutil.copy(f, out / Path(f).name)
            figs.append(Path(f).name)
    shutil.rmtree(out / "detector", ignore_errors=True)  # its figures are copied next to the page
    if (out / "angle_boxplot.png").is_file():
        figs.append("angle_boxplot.png")
    page = [
        "# zgrasp against the paper",
        "",
        "Jiménez-Moreno et al., IJECE 2020 (Faster R-CNN + angle CNN, RRP arm, V-REP) beside "
        "zgrasp, measured on fresh simulator seeds on a 2-core CPU without a GPU."
        + (" **Quick run: small samples, rough figures.**" if args.quick else ""),
        "",
        *_table(m),
        "",
        *[f"![{f}]({f})" for f in figs],
        "",
        f"Generated by `grasp report{' --quick' if args.quick else ''} --out {args.out}` "
        f"on {time.strftime('%Y-%m-%d %H:%M')}"
        + (
            ", from the JSON the commands in the table printed."
            if any(getattr(args, f"{n}_json") for n in MEASUREMENTS)
            else "."
        ),
    ]
    (out / "report.md").write_text("\n".join(page) + "\n")
    (out / "report.json").write_text(json.dumps({k: v[0] for k, v in m.items()}, indent=1))
    return {"out": str(out / "report.md"), "figures": figs, "quick": args.quick}


def add_parser(sub: argparse._SubParsersAction) -> None:
    """The ``report`` subcommand."""
    r = sub.add_parser("report", help="the paper's table beside ours (report.md with figures)")
    r.add_argument("--out", required=True, help="directory for report.md and its figures")
    r.add_argument("--quick", action="store_true", help="small samples (CI)")
    for name in MEASUREMENTS:
        r.add_argument(
            f"--{name}-json",
            default=None,
            metavar="FILE",
            help=f"read the {name} measurement instead of running it",
        )
        r.add_argument(
            f"--{name}-cmd",
            default=None,
            metavar="TEXT",
            help=f"the command that printed --{name}-json, for the table (default: the file)",
        )
