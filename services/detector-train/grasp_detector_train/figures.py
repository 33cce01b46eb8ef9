"""The evaluation's figures, as PNGs (matplotlib, Agg backend).

The paper's figure 4 (the confusion matrix, background included) and figure 5 (example
images with their detections drawn on).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from grasp_detector.model import CLASSES
from grasp_detector_train.metrics import LABELS, ignored


def plot_confusion(cm: np.ndarray, path: Path, title: str) -> None:
    """The paper's figure 4: counts and row percentages, background included."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = cm.sum(axis=1, keepdims=True)
    pct = np.divide(cm, rows, out=np.zeros(cm.shape, float), where=rows > 0)
    fig, ax = plt.subplots(figsize=(5.6, 4.8))
    ax.imshow(pct, cmap="Blues", vmin=0, vmax=1)
    for i in range(4):
        for j in range(4):
            if i == 0 and j == 0:
                continue
            ax.text(
                j,
                i,
                f"{cm[i, j]}\n{100 * pct[i, j]:.1f}%" if rows[i, 0] else f"{cm[i, j]}",
                ha="center",
                va="center",
                color="white" if pct[i, j] > 0.6 else "black",
                fontsize=9,
            )
    ax.set_xticks(range(4), LABELS, rotation=30, ha="right")
    ax.set_yticks(range(4), LABELS)
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_examples(
    panels: list[tuple[np.ndarray, dict, str]], path: Path, threshold: float, title: str
) -> None:
    """The paper's figure 5: images with their detections (class and score) drawn on.

    Ignore regions (objects more than half outside the frame) are dashed grey boxes.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    colours = {1: "#ff3030", 2: "#30a0ff", 3: "#30ff60"}
    cols = 4
    rows = (len(panels) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, (img, p, caption) in zip(axes.ravel(), panels, strict=False):
        ax.imshow(img)
        for x1, y1, x2, y2 in p.get("ignored", ()):  # ignore regions: objects mostly cut off
            ax.add_patch(
                Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec="#888888", lw=1, ls="--")
            )
        for x1, y1, x2, y2 in p.get("subject", ()):  # a hard case's subject: its true box
            ax.add_patch(
                Rectangle(
                    (x1 - 2, y1 - 2),
                    x2 - x1 + 4,
                    y2 - y1 + 4,
                    fill=False,
                    ec="#ffd000",
                    lw=1.2,
                    ls="--",
                )
            )
        for box, lab, s in zip(p["boxes"], p["labels"], p["scores"], strict=True):
            if s < threshold:
                continue
            x1, y1, x2, y2 = box
            c = colours[int(lab)]
            ax.add_patch(Rectangle((x1, y1), x2 - x1, y2 - y1, fill=False, ec=c, lw=1.5))
            ax.text(
                x1,
                max(y1 - 2, 6),
                f"{CLASSES[int(lab) - 1]} {s:.2f}",
                color="black",
                fontsize=7,
                bbox={"facecolor": c, "alpha": 0.8, "pad": 1, "lw": 0},
            )
        ax.set_title(caption, fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(
    out_dir: Path,
    name: str,
    model_id: str,
    cm: np.ndarray,
    n_ignored: int,
    data,
    preds: list[dict],
    distractor_data,
    dpreds: list[dict] | None,
    threshold: float,
    truncation_ignore: float | None,
) -> list[str]:
    """Both figures of one evaluation under ``out_dir``; their paths.

    ``cm``: the confusion matrix (metrics.confusion), ``n_ignored`` the cut-off objects it
    left out (for the title). Examples: the first 8 test images and the first 4 distractor
    scenes (when given), with their ignore regions dashed.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    cm_path = out_dir / f"confusion_{name or 'detector'}.png"
    ignored_note = f", {n_ignored} cut-off objects ignored" if n_ignored else ""
    plot_confusion(cm, cm_path, f"{model_id}\n{len(data)} test images{ignored_note}")

    def ign(d, i: int) -> np.ndarray:
        return d.boxes[i][ignored(d, i, truncation_ignore)]

    n_test = min(8, len(data))
    panels = [
        (data.images[i], preds[i] | {"ignored": ign(data, i)}, f"test {data.image_ids[i]}")
        for i in range(n_test)
    ]
    if distractor_data is not None:
        panels += [
            (
                distractor_data.images[i],
                dpreds[i] | {"ignored": ign(distractor_data, i)},
                f"distractors {i}",
            )
            for i in range(min(4, len(distractor_data)))
        ]
    ex_path = out_dir / f"examples_{name or 'detector'}.png"
    plot_examples(panels, ex_path, threshold, f"{model_id} (score >= {threshold})")
    return [str(cm_path), str(ex_path)]
