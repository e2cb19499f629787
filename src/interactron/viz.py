"""Pictures people would rather look at than read: contact sheets of frames with boxes."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont


def _colour(k: int) -> tuple[int, int, int]:
    """A distinct, stable colour per category index."""
    hue = (k * 0.61803398875) % 1.0
    rgb = np.clip(np.abs(((hue * 6 + np.array([0, 4, 2])) % 6) - 3) - 1, 0, 1)
    return tuple(int(60 + 195 * c) for c in rgb)  # type: ignore[return-value]


def draw_boxes(rgb: np.ndarray, boxes: np.ndarray, labels: list[str], cats: np.ndarray,
               scale: int = 2, caption: str | None = None) -> Image.Image:
    """An upscaled copy of ``rgb`` with one labelled rectangle per box."""
    h, w = rgb.shape[:2]
    im = Image.fromarray(rgb).resize((w * scale, h * scale), Image.NEAREST)
    draw = ImageDraw.Draw(im)
    font = ImageFont.load_default()
    for box, label, cat in zip(boxes, labels, cats, strict=True):
        x0, y0, x1, y1 = (float(v) * scale for v in box)
        colour = _colour(int(cat))
        draw.rectangle([x0, y0, x1 - 1, y1 - 1], outline=colour, width=1)
        tw = draw.textlength(label, font=font)
        ty = max(0.0, y0 - 11)
        draw.rectangle([x0, ty, x0 + tw + 2, ty + 10], fill=colour)
        draw.text((x0 + 1, ty - 1), label, fill=(0, 0, 0), font=font)
    if caption:
        draw.rectangle([0, h * scale - 12, draw.textlength(caption, font=font) + 4, h * scale],
                       fill=(0, 0, 0))
        draw.text((2, h * scale - 12), caption, fill=(255, 255, 255), font=font)
    return im


def detection_labels(det: dict[str, Any], categories: list[str], threshold: float
                     ) -> tuple[Any, list[str]]:
    """Which of ``det``'s detections (scores, labels: tensors) reach ``threshold`` (a mask),
    and their labels as 'class 0.87'."""
    keep = det["scores"] >= threshold
    return keep, [f"{categories[c]} {s:.2f}" for c, s in
                  zip(det["labels"][keep].tolist(), det["scores"][keep].tolist(), strict=True)]


def draw_detections(rgb: np.ndarray, det: dict[str, Any], categories: list[str],
                    threshold: float, caption: str) -> Image.Image:
    """``rgb`` with the detections (xyxy pixel boxes, scores, labels) reaching ``threshold``."""
    keep, labels = detection_labels(det, categories, threshold)
    return draw_boxes(rgb, det["boxes"][keep].numpy(), labels, det["labels"][keep].numpy(),
                      caption=caption)


def draw_truth(rgb: np.ndarray, boxes: np.ndarray, cats: np.ndarray, categories: list[str],
               caption: str) -> Image.Image:
    """``rgb`` with its ground-truth boxes (category indices ``cats``), named."""
    return draw_boxes(rgb, boxes, [categories[c] for c in cats], cats, caption=caption)


def contact_sheet(tiles: list[Image.Image], columns: int, title: str | None = None
                  ) -> Image.Image:
    """Tiles on a grid, ``columns`` wide, with an optional title bar."""
    if not tiles:
        raise ValueError("contact_sheet needs at least one tile")
    tw, th = tiles[0].size
    rows = -(-len(tiles) // columns)
    top = 16 if title else 0
    sheet = Image.new("RGB", (columns * tw, rows * th + top), (32, 32, 32))
    for k, tile in enumerate(tiles):
        sheet.paste(tile, ((k % columns) * tw, top + (k // columns) * th))
    if title:
        ImageDraw.Draw(sheet).text((4, 2), title, fill=(255, 255, 255))
    return sheet


def save_png(image: Image.Image, path: str | Path) -> Path:
    """Write ``image`` to ``path`` (folders made as needed); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    image.save(path)
    return path


def plot_training_curve(log_path: str | Path, png: str | Path) -> Path:
    """Loss and test AP50 against minutes, from a run's ``log.jsonl`` (each line checked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from interactron.runlog import read_log

    entries = read_log(Path(log_path))
    train = [e for e in entries if "loss" in e]
    evals = [e for e in entries if "test_AP50" in e]
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    ax.plot([e["minutes"] for e in train], [e["loss"] for e in train], color="tab:grey",
            lw=0.8, label="training loss")
    ax.set_xlabel("minutes")
    ax.set_ylabel("loss")
    ax2 = ax.twinx()
    ax2.plot([e["minutes"] for e in evals], [e["test_AP50"] for e in evals], "o-",
             color="tab:blue", label="AP50 (test, frame 0)")
    ax2.plot([e["minutes"] for e in evals], [e["test_AP"] for e in evals], "s--",
             color="tab:green", label="AP")
    ax2.set_ylim(0, 1)
    ax2.set_ylabel("COCO metric")
    lines = ax.get_legend_handles_labels()[0] + ax2.get_legend_handles_labels()[0]
    ax2.legend(lines, [str(h.get_label()) for h in lines], loc="center right", fontsize=8)
    fig.tight_layout()
    path = Path(png)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
