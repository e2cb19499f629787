"""Pictures people would rather look at than read: contact sheets of frames with boxes."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont


def _colour(k: int) -> tuple[int, int, int]:
    """A distinct, stable colour per category index."""
    hue = (k * 0.61803398875) % 1.0
    rgb = np.clip(np.abs(((hue * 6 + np.array([0, 4, 2])) % 6) - 3) - 1, 0, 1)
    return tuple(int(60 + 195 * c) for c in rgb)  # type: ignore[return-value]


LABEL_H = 11  # a label's height in pixels (the default font is 10 px)
Rect = tuple[float, float, float, float]  # x0, y0, x1, y1


def _overlap(a: Rect, b: Rect) -> float:
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


def place_label(box: Rect, width: float, size: tuple[int, int], taken: list[Rect]) -> Rect:
    """Where a label ``width`` wide goes for ``box`` in an image of ``size``: inside the image
    (never cut off at an edge), overlapping the labels already placed (``taken``, which may
    hold the caption) as little as it can; above the box where that is free, else inside its
    top, below it, or the nearest free row."""
    w, h = size
    x = min(max(0.0, box[0]), max(0.0, w - width))
    rows = [box[1] - LABEL_H, box[1], box[3]]
    rows += sorted(range(0, h - LABEL_H + 1, 2), key=lambda y: abs(y - rows[0]))
    best, cost = None, float("inf")
    for y in rows:
        y = min(max(0.0, y), h - LABEL_H)
        rect = (x, y, x + width, y + LABEL_H)
        c = sum(_overlap(rect, t) for t in taken)
        if c < cost:
            best, cost = rect, c
        if c == 0:
            break
    return best  # type: ignore[return-value]


def wrap(text: str, width: float, measure: Callable[[str], float]) -> list[str]:
    """``text`` broken at spaces into lines no wider than ``width`` (as ``measure`` gives a
    string's width), each of its own lines (at newlines) on its own; a word wider than
    ``width`` stays whole on a line of its own."""
    lines: list[str] = []
    for part in text.split("\n"):
        line = ""
        for word in part.split(" "):
            trial = f"{line} {word}" if line else word
            if line and measure(trial) > width:
                lines.append(line)
                line = word
            else:
                line = trial
        lines.append(line)
    return lines


def draw_boxes(rgb: np.ndarray, boxes: np.ndarray, labels: list[str], cats: np.ndarray,
               scale: int = 2, caption: str | None = None,
               styles: list[str] | None = None) -> Image.Image:
    """An upscaled copy of ``rgb`` with one labelled rectangle per box (``styles``: 'solid',
    'thick' or 'dashed' per box; default solid). Labels stay inside the picture and off each
    other and the caption (at the bottom, wrapped to the width; lines apart at '\\n')."""
    h, w = rgb.shape[:2]
    im = Image.fromarray(rgb).resize((w * scale, h * scale), Image.NEAREST)
    size = im.size
    draw = ImageDraw.Draw(im)
    font = ImageFont.load_default()
    taken: list[Rect] = []
    lines = wrap(caption, size[0] - 4, lambda t: draw.textlength(t, font=font)) if caption else []
    if lines:  # kept free of labels, drawn last: over every box
        taken.append((0, size[1] - 12 * len(lines),
                      max(draw.textlength(line, font=font) for line in lines) + 4, size[1]))
    styles = styles or ["solid"] * len(labels)
    placed = []
    for box, label, cat, style in zip(boxes, labels, cats, styles, strict=True):
        x0, y0, x1, y1 = (float(v) * scale for v in box)
        colour = _colour(int(cat))
        if style == "dashed":
            _dashed(draw, (x0, y0, x1 - 1, y1 - 1), colour)
        else:
            draw.rectangle([x0, y0, x1 - 1, y1 - 1], outline=colour,
                           width=3 if style == "thick" else 1)
        rect = place_label((x0, y0, x1, y1), draw.textlength(label, font=font) + 2, size, taken)
        taken.append(rect)
        placed.append((rect, label, colour))
    for rect, label, colour in placed:  # over every box: no outline crosses a label
        draw.rectangle([rect[0], rect[1], rect[2], rect[3] - 1], fill=colour)
        draw.text((rect[0] + 1, rect[1] - 1), label, fill=(0, 0, 0), font=font)
    if lines:
        draw.rectangle(taken[0], fill=(0, 0, 0))
        for k, line in enumerate(lines):
            draw.text((2, taken[0][1] + 12 * k), line, fill=(255, 255, 255), font=font)
    return im


def _dashed(draw: ImageDraw.ImageDraw, rect: Rect, colour: tuple[int, int, int],
            dash: int = 4) -> None:
    """A rectangle outline of ``dash``-pixel dashes."""
    x0, y0, x1, y1 = rect
    for x in np.arange(x0, x1, 2 * dash):
        for y in (y0, y1):
            draw.line([x, y, min(x + dash, x1), y], fill=colour)
    for y in np.arange(y0, y1, 2 * dash):
        for x in (x0, x1):
            draw.line([x, y, x, min(y + dash, y1)], fill=colour)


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
