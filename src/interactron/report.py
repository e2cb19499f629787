"""Results of trained runs: the main table (mean ± std over seeds, next to the paper) and the
learning curves, as markdown, JSON and PNG.

Reads ``{runs}/{method}/seed*/`` (``test_metrics.json`` is the final, weight-averaged model;
``log.jsonl`` the curve) and evaluates the pretrained detector and the "no train at test"
ablation on the spot from the feature cache (seconds).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from interactron.evaluate import METRICS

PAPER = {  # Table 1 and Table 3 of the paper (AI2-THOR, 5 frames)
    "single-frame": {"AP": 0.256, "AP50": 0.448, "AP75": 0.207, "APs": 0.112, "APm": 0.368,
                     "APl": 0.605},
    "multi-frame": {"AP": 0.288, "AP50": 0.517, "AP75": 0.299, "APs": 0.132, "APm": 0.452,
                    "APl": 0.697},
    "interactron-rand": {"AP": 0.313, "AP50": 0.551, "AP75": 0.320, "APs": 0.167,
                         "APm": 0.477, "APl": 0.710},
    "interactron": {"AP": 0.328, "AP50": 0.575, "AP75": 0.331, "APs": 0.174, "APm": 0.480,
                    "APl": 0.733},
    "interactron (no train at test)": {"AP50": 0.28},
}
ORDER = ("single-frame", "multi-frame", "interactron-rand", "interactron",
         "interactron (no train at test)")


def seed_runs(runs: Path, method: str) -> list[Path]:
    return sorted(p for p in (runs / method).glob("seed*") if (p / "test_metrics.json").is_file())


def collect_rows(runs: Path, detector: Path | None = None) -> dict[str, list[dict[str, Any]]]:
    """Per method, the test metrics of each seed (evaluating what is not stored)."""
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.evaluate import evaluate_method
    from interactron.train import load_method

    rows: dict[str, list[dict[str, Any]]] = {}
    for method in ("multi-frame", "interactron-rand", "interactron"):
        for run in seed_runs(runs, method):
            rows.setdefault(method, []).append(json.loads((run / "test_metrics.json")
                                                          .read_text()))
            if method == "interactron":  # the ablation: policy rollout, no inner step
                model = load_method(run)
                model.adapt_at_test = False
                store = Store(model.cfg.store)
                cache = build_cache(model.detector, model.cfg.train.detector, store, "test",
                                    model.cfg.train.feature_dtype, progress=False)
                rows.setdefault("interactron (no train at test)", []).append(
                    evaluate_method(model, cache, store, "test", model.cfg.seed))
    if detector is not None and (detector / "model.safetensors").is_file():
        model = load_method(detector)
        store = Store(model.cfg.store)
        cache = build_cache(model.detector, detector, store, "test",
                            model.cfg.train.feature_dtype, progress=False)
        rows["single-frame"] = [evaluate_method(model, cache, store, "test", model.cfg.seed)]
    return rows


def summarise(rows: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Mean and std (over seeds) of every metric, per method."""
    out = {}
    for method, runs in rows.items():
        values = {k: np.array([r[k] for r in runs], dtype=float) for k in METRICS}
        out[method] = {"seeds": len(runs), **{k: float(v.mean()) for k, v in values.items()},
                       **{f"{k}_std": float(v.std()) for k, v in values.items()}}
    return out


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    lines = ["| method | seeds | " + " | ".join(METRICS) + " | paper AP50 |",
             "|---" * (len(METRICS) + 3) + "|"]
    for method in ORDER:
        if method not in summary:
            continue
        s = summary[method]
        cells = [f"{s[k]:.3f} ± {s[k + '_std']:.3f}" if s["seeds"] > 1 else f"{s[k]:.3f}"
                 for k in METRICS]
        paper = PAPER.get(method, {}).get("AP50")
        lines.append(f"| {method} | {s['seeds']} | " + " | ".join(cells)
                     + f" | {paper if paper is not None else '–'} |")
    return "\n".join(lines)


def plot_curves(runs: Path, png: Path) -> Path:
    """Left: test AP50 (logged, never used for selection) against epochs, every method and
    seed. Right: what the inner step gains on the training batches' frame-0 loss (percent of
    the unadapted loss, averaged per epoch): how far the learned loss has been learned."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, gx) = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110)
    colours = {"multi-frame": "tab:orange", "interactron-rand": "tab:green",
               "interactron": "tab:red"}
    for method, colour in colours.items():
        for k, run in enumerate(sorted((runs / method).glob("seed*"))):
            log = run / "log.jsonl"
            if not log.is_file():
                continue
            entries = [json.loads(x) for x in log.read_text().splitlines() if x]
            pts = [(e["epoch"], e["test_AP50"]) for e in entries if "test_AP50" in e]
            label = f"{method} ({run.name})"
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", color=colour, alpha=0.5 + 0.5 * (k == 0),
                        ms=3, label=label)
            gains = [(int(e["epoch"]), 100 * e["inner_gain"] / e["loss_unadapted"])
                     for e in entries if "inner_gain" in e]
            if gains:
                epochs = sorted({g[0] for g in gains})
                gx.plot([x + 0.5 for x in epochs],
                        [np.mean([g for x, g in gains if x == ep]) for ep in epochs], "o-",
                        color=colour, alpha=0.5 + 0.5 * (k == 0), ms=3, label=label)
    ax.set_xlabel("epoch (passes over the training tasks)")
    ax.set_ylabel("test AP50, frame 0")
    gx.set_xlabel("epoch")
    gx.set_ylabel("inner-step gain, % of frame-0 loss (train)")
    gx.axhline(0, color="grey", lw=0.8)
    for a in (ax, gx):
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return png


def write_report(runs: str | Path, out: str | Path, detector: str | Path | None = None
                 ) -> Path:
    """results.json, results.md and curves.png under ``out``."""
    runs, out = Path(runs), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarise(collect_rows(runs, Path(detector) if detector else None))
    (out / "results.json").write_text(json.dumps({"summary": summary, "paper": PAPER},
                                                 indent=1))
    plot_curves(runs, out / "curves.png")
    import datetime
    import os
    import platform

    import torch

    made = (f"`interactron report --runs {runs} --out {out}`, "
            f"{datetime.date.today().isoformat()}, {platform.machine()} with "
            f"{os.cpu_count()} CPUs, torch {torch.__version__}")
    (out / "results.md").write_text("# Results on the test tasks (frame 0)\n\n"
                                    f"Made by {made}. Mean ± std over seeds; the single-"
                                    "frame row is the pretrained detector.\n\n"
                                    + markdown_table(summary)
                                    + "\n\n![Learning curves](curves.png)\n")
    return out
