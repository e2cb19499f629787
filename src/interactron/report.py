"""Results of trained runs: the main table (mean ± std over seeds, next to the paper) and the
learning curves, as markdown, JSON and PNG.

Reads ``{runs}/{method}/seed*/`` (``test_metrics.json`` is the final, weight-averaged model;
``log.jsonl`` the curve), or ``{runs}/{method}/`` where it is an exported copy such as a
shipped checkpoint, and evaluates the pretrained detector, the "no train at test" ablation and
the exported copies on the spot from the feature cache (seconds).
"""

from __future__ import annotations

import itertools
import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from interactron.coco import METRICS, MINUS_ONE
from interactron.integrity import read_json
from interactron.methods import TRAINABLE
from interactron.pooled_metric import POOLED_METRICS
from interactron.runlog import read_log

METRICS_FIX = ("delete it and rerun the run's `interactron train` command: its final "
               "evaluation is made again")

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
ORDER = ("single-frame", *TRAINABLE, "interactron (no train at test)")
REPORT_POOLED = ("pooled_ap50", "pooled_ap")  # the authors' metric's columns in the tables
POOLED_NOTE = ("pooled AP50 / pooled AP: the authors' evaluator's metric (one precision-recall "
               "curve pooled over all classes, its own interpolation and miss counting; "
               "`interactron.pooled_metric`), the kind of number the paper reports; not COCO "
               "AP.")
COLOURS = dict(zip(TRAINABLE, ("tab:orange", "tab:green", "tab:red"), strict=True))


class ReportError(RuntimeError):
    """Nothing to report (no finished runs where the report looks)."""


def exported(run: Path) -> bool:
    """Whether ``run`` is an exported copy (`interactron export`, the shipped checkpoints):
    final weights without a training state or stored test metrics."""
    return ((run / "model.safetensors").is_file() and (run / "meta.json").is_file()
            and not (run / "state.pt").is_file())


def seed_runs(runs: Path, method: str) -> list[Path]:
    """The finished runs of ``method`` under ``runs``: ``seed*/`` with ``test_metrics.json``,
    or ``{method}/`` itself where it is an exported copy (e.g. ``checkpoints/cpu``)."""
    if exported(runs / method):
        return [runs / method]
    return sorted(p for p in (runs / method).glob("seed*") if (p / "test_metrics.json").is_file())


def collect_rows(runs: Path, detector: Path | None = None, store: Path | None = None
                 ) -> dict[str, list[dict[str, Any]]]:
    """Per method, the test metrics of each seed (evaluating what is not stored, on ``store``
    or else each checkpoint config's); a :class:`ReportError` where ``runs`` holds no
    finished run."""
    from interactron.evaluation import evaluate_checkpoint

    if not runs.is_dir():
        raise ReportError(f"--runs {runs} does not exist; pass the train.out of your runs "
                          "(e.g. runs/cpu), or train one first with `interactron train`")
    if not any(seed_runs(runs, m) for m in TRAINABLE):
        raise ReportError(f"no finished run in {runs} (looked for {{{','.join(TRAINABLE)}}}"
                          "/seed*/test_metrics.json or an exported {method}/); train one with "
                          "`interactron train` or pass the --runs that holds them")
    rows: dict[str, list[dict[str, Any]]] = {}
    for method in TRAINABLE:
        for run in seed_runs(runs, method):
            stored = run / "test_metrics.json"
            rows.setdefault(method, []).append(
                read_json(stored, METRICS_FIX) if stored.is_file()
                else evaluate_checkpoint(run, store))
            if method == "interactron":  # the ablation: policy rollout, no inner step
                rows.setdefault("interactron (no train at test)", []).append(
                    evaluate_checkpoint(run, store, values={"adapt": {"at_test": False}}))
    if detector is not None and (detector / "model.safetensors").is_file():
        rows["single-frame"] = [evaluate_checkpoint(detector, store)]
    return rows


def summarise(rows: dict[str, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """Mean and std (over seeds) of every metric, per method (the authors' pooled metrics
    where every seed has them: metrics stored before they existed lack them)."""
    out = {}
    for method, runs in rows.items():
        keys = [*METRICS, *(k for k in POOLED_METRICS if all(k in r for r in runs))]
        values = {k: np.array([r[k] for r in runs], dtype=float) for k in keys}
        out[method] = {"seeds": len(runs), **{k: float(v.mean()) for k, v in values.items()},
                       **{f"{k}_std": float(v.std()) for k, v in values.items()}}
    return out


def metric_table(rows: list[tuple[str, dict[str, Any], float | None]], label: str = "row"
                 ) -> str:
    """A markdown table of (name, summary, paper AP50) rows: every metric, mean ± std over
    seeds where there are several; then the authors' pooled metric (REPORT_POOLED) where
    any row has it ('–' in a row without)."""
    pooled = [k for k in REPORT_POOLED if any(k in s for _, s, _ in rows)]
    names = [*METRICS, *(POOLED_METRICS[k] for k in pooled)]
    lines = [f"| {label} | seeds | " + " | ".join(names) + " | paper AP50 |",
             "|---" * (len(names) + 3) + "|"]
    for name, s, paper in rows:
        cells = [metric_cell(s, k) for k in (*METRICS, *pooled)]
        lines.append(f"| {name} | {s['seeds']} | " + " | ".join(cells)
                     + f" | {'–' if paper is None else paper} |")
    if any(s[k] == -1 for _, s, _ in rows for k in METRICS):
        lines += ["", f"AP of {MINUS_ONE}."]
    if pooled:
        lines += ["", POOLED_NOTE]
    return "\n".join(lines)


def metric_cell(s: dict[str, Any], key: str) -> str:
    """One summary cell: mean ± std over seeds where there are several; '–' if missing."""
    if key not in s:
        return "–"
    return f"{s[key]:.3f} ± {s[key + '_std']:.3f}" if s["seeds"] > 1 else f"{s[key]:.3f}"


def markdown_table(summary: dict[str, dict[str, Any]]) -> str:
    """The main table (``interactron report``), in the paper's row order."""
    return metric_table([(m, summary[m], PAPER.get(m, {}).get("AP50")) for m in ORDER
                         if m in summary], label="method")


def plot_curves(runs: Path, png: Path) -> Path:
    """Left: test AP50 (logged, never used for selection) against epochs, every method and
    seed. Right: what the inner step gains on the training batches' frame-0 loss (percent of
    the unadapted loss, averaged per epoch): how far the learned loss has been learned."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, gx) = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110)
    for method, colour in COLOURS.items():
        for k, run in enumerate(sorted((runs / method).glob("seed*"))):
            log = run / "log.jsonl"
            if not log.is_file():
                continue
            entries = read_log(log)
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
        if a.get_legend_handles_labels()[0]:  # a run with no logged points draws nothing
            a.legend(fontsize=7)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    plt.close(fig)
    return png


def write_report(runs: str | Path, out: str | Path, detector: str | Path | None = None,
                 store: str | Path | None = None) -> Path:
    """results.json, results.md and curves.png under ``out`` (``store``: where to score what
    has no stored metrics; default: each checkpoint config's store)."""
    runs, out = Path(runs), Path(out)
    summary = summarise(collect_rows(runs, Path(detector) if detector else None,
                                     Path(store) if store else None))
    out.mkdir(parents=True, exist_ok=True)  # after the rows: a failed report leaves nothing
    (out / "results.json").write_text(json.dumps({"summary": summary, "paper": PAPER},
                                                 indent=1))
    if has_logs(runs):
        plot_curves(runs, out / "curves.png")
        curves = "\n\n![Learning curves](curves.png)\n"
    else:  # exported checkpoints (checkpoints/) keep no training log
        curves = ("\n\nNo learning curves: these runs hold no training log (log.jsonl), as "
                  "exported checkpoints do not.\n")
    import datetime
    import os
    import platform

    import torch

    scored = f" --store {store}" if store else ""
    made = (f"`interactron report --runs {runs}{scored} --out {out}`, "
            f"{datetime.date.today().isoformat()}, {platform.machine()} with "
            f"{os.cpu_count()} CPUs, torch {torch.__version__}")
    (out / "results.md").write_text("# Results on the test tasks (frame 0)\n\n"
                                    f"Made by {made}. Mean ± std over seeds; the single-"
                                    "frame row is the pretrained detector.\n\n"
                                    + markdown_table(summary) + curves)
    return out


def has_logs(runs: Path) -> bool:
    """Whether any trained method's run under ``runs`` kept its training log."""
    return any(log for m in TRAINABLE for log in (runs / m).glob("seed*/log.jsonl"))


# --- the study report (`interactron reproduce`) ----------------------------------------------
PAPER_AP50 = {  # AP50 of the paper's ablation tables (3, 4, 5), appendix and Table 2
    "interactron (no train at test)": 0.28,
    "interactron-rand (repeated first frame)": 0.51,
    "multi-frame + pseudo-labels": 0.538,
    "interactron (5 frames)": 0.575, "interactron (7 frames)": 0.568,
    "interactron (9 frames)": 0.579, "multi-frame (5 frames)": 0.517,
    "multi-frame (7 frames)": 0.518, "multi-frame (9 frames)": 0.521,
}
PAPER_TRANSFER = {  # Table 2 (AI2-THOR -> Habitat); AP75 not given
    "single-frame (default domain)": {"AP": 0.17, "AP50": 0.20, "APs": 0.08, "APm": 0.17,
                                      "APl": 0.30},
    "single-frame (alt domain included)": {"AP": 0.24, "AP50": 0.30, "APs": 0.13, "APm": 0.22,
                                           "APl": 0.39},
    "interactron-rand": {"AP": 0.22, "AP50": 0.26, "APs": 0.14, "APm": 0.19, "APl": 0.32},
    "interactron": {"AP": 0.22, "AP50": 0.27, "APs": 0.16, "APm": 0.20, "APl": 0.32},
}
TABLES = {  # table -> (title, rows of the main table shown beside its own rows)
    "main": ("Main table (paper Table 1)", ()),
    "no-train": ("No train at test (paper Table 3)", ("single-frame", "multi-frame",
                                                      "interactron-rand", "interactron")),
    "repeated": ("Repeated first frame (paper Table 5)", ("single-frame", "multi-frame",
                                                          "interactron-rand")),
    "peers": ("Hand-designed test-time losses (pseudo-labels: paper appendix; TENT: not in "
              "the paper)", ("single-frame", "multi-frame", "interactron-rand", "interactron")),
    "levers": ("Named departures from the paper, one at a time (on the method each row "
               "names, first seed)", ("single-frame", "multi-frame", "interactron-rand",
                                      "interactron")),
    "in-domain": ("In-domain controls: θ trained on the tasks with the plain detection loss, "
                  "no adaptation, at the methods' budget", ("single-frame", "multi-frame",
                                                            "interactron-rand", "interactron")),
    "frames": ("Number of frames (paper Table 4)", ("single-frame",)),
    "transfer": ("Transfer to the alt appearance domain (paper Table 2: AI2-THOR -> Habitat)",
                 ()),
}


# a row of the frames table: "interactron (7 frames, 200 tasks)"
FRAMES_ROW = re.compile(r"^(?P<method>[\w-]+) \((?P<frames>\d+) frames(?P<tasks>[^)]*)\)$")


def paper_ap50(table: str, row: str) -> float | None:
    """The paper's AP50 of a row of a table (None where the paper has none; a frames row
    trained on fewer tasks gets the paper's row of as many frames)."""
    if table == "transfer":
        return PAPER_TRANSFER.get(row, {}).get("AP50")
    m = FRAMES_ROW.match(row)
    if m and table == "frames":
        row = f"{m['method']} ({m['frames']} frames)"
    return PAPER.get(row, {}).get("AP50", PAPER_AP50.get(row))


def table_markdown(table: str, summary: dict[str, dict[str, Any]],
                   main: dict[str, dict[str, Any]]) -> str:
    """One table: the context rows from the main table, then the table's own rows."""
    title, context = TABLES[table]
    rows = [(r, main[r]) for r in context if r in main] + list(summary.items())
    return f"### {title}\n\n" + metric_table([(n, r, paper_ap50(table, n)) for n, r in rows])


TIE = 0.002  # AP50 differences this small (or within a seed std) are called ties
TOY = {"smoke": "**This is the smoke preset:** a detector pretrained for 12 steps and methods "
                "trained for seconds on 3 tasks of 64 px frames. It checks that every stage "
                "runs; metrics at or near zero are expected, and so are orderings that do not "
                "hold. An AP of -1 means the 2 test tasks hold no object of that size."}


def claims(s: dict[str, dict[str, dict[str, Any]]],
           matches: Callable[[str, str], list[Any] | None] | None = None,
           resamples: int = 1000) -> list[str]:
    """The paper's orderings, each checked against the measured AP50 means; where both rows
    were scored task by task (``matches(table, row)``: each seed's
    :class:`~interactron.stats.Matches` on the table's tasks, or None), an ordering holds
    only if its paired-bootstrap 95 % interval over tasks excludes 0 as well."""
    from interactron.stats import interval_text, paired_bootstrap

    def get(table: str, row: str) -> dict[str, Any] | None:
        return s.get(table, {}).get(row)

    pairs = [("main", "interactron-rand", "main", "multi-frame", "Table 1"),
             ("main", "multi-frame", "main", "single-frame", "Table 1"),
             ("main", "interactron", "main", "interactron-rand", "Table 1"),
             ("main", "single-frame", "no-train", "interactron (no train at test)", "Table 3"),
             ("main", "interactron-rand", "repeated", "interactron-rand (repeated first frame)",
              "Table 5"),
             ("repeated", "interactron-rand (repeated first frame)", "main", "single-frame",
              "Table 5"),
             ("peers", "multi-frame + pseudo-labels", "main", "multi-frame", "appendix"),
             ("main", "interactron", "peers", "multi-frame + pseudo-labels", "appendix"),
             ("transfer", "interactron", "transfer", "single-frame (default domain)", "Table 2"),
             ("transfer", "single-frame (alt domain included)", "transfer", "interactron",
              "Table 2")]
    out = []
    for ta, a, tb, b, where in pairs:
        ra, rb = get(ta, a), get(tb, b)
        if ra is None or rb is None:
            continue
        va, vb = ra["AP50"], rb["AP50"]
        noise = max(ra["AP50_std"], rb["AP50_std"], TIE)
        verdict = ("holds" if va - vb > noise else "does NOT hold" if vb - va > noise
                   else "is a tie (within seed noise)")
        ci = None
        ma, mb = (None, None) if matches is None else (matches(ta, a), matches(tb, b))
        if ma and mb:
            ci = paired_bootstrap(ma, mb, resamples)["AP50"]
            if verdict != "is a tie (within seed noise)" and ci["lo"] <= 0 <= ci["hi"]:
                verdict = "is a tie (its interval over tasks holds 0)"
        interval = "" if ci is None else f"; gain {interval_text(ci)} over tasks"
        out.append(f"- {where}: {a} > {b}: {verdict} here ({va:.4f} vs {vb:.4f}{interval}).")
    return out


def plot_bars(s: dict[str, dict[str, dict[str, Any]]], png: Path) -> Path:
    """Left: AP50 (mean ± std over seeds) of every row of the main, ablation and peer tables,
    the paper's as markers. Right: each row's gain over the single-frame detector, in AP50
    points, here and in the paper (values differ by benchmark; gains are comparable)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(t, r, v) for t in ("main", "no-train", "repeated", "peers") for r, v in
            s.get(t, {}).items()]
    names = [r for _, r, _ in rows]
    x = np.arange(len(rows))
    colours = ["tab:blue" if t == "main" else "tab:grey" for t, _, _ in rows]
    paper = [paper_ap50(t, r) for t, r, _ in rows]
    base, paper_base = s["main"]["single-frame"]["AP50"], PAPER["single-frame"]["AP50"]
    fig, (ax, gx) = plt.subplots(1, 2, figsize=(max(10.0, 1.6 * len(rows) + 2), 4.4), dpi=110)
    ax.bar(x, [v["AP50"] for _, _, v in rows], yerr=[v["AP50_std"] for _, _, v in rows],
           capsize=3, color=colours, label="this benchmark (mean ± std over seeds)")
    ax.plot([i for i, q in enumerate(paper) if q is not None],
            [q for q in paper if q is not None], "r_", ms=18, mew=2, label="paper (AI2-THOR)")
    ax.set_ylabel("AP50, frame 0 of the test tasks")
    gx.bar(x - 0.2, [100 * (v["AP50"] - base) for _, _, v in rows], 0.4,
           yerr=[100 * v["AP50_std"] for _, _, v in rows], capsize=3, color=colours,
           label="here")
    gx.bar([i + 0.2 for i, q in enumerate(paper) if q is not None],
           [100 * (q - paper_base) for q in paper if q is not None], 0.4, color="tab:red",
           alpha=0.6, label="paper")
    gx.axhline(0, color="black", lw=0.8)
    gx.set_ylabel("AP50 gain over single-frame (points)")
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    here = [Patch(color="tab:blue", label="main table, here (mean ± std over seeds)"),
            Patch(color="tab:grey", label="ablations and peers, here")]
    for a, paper_mark in ((ax, Line2D([], [], color="r", marker="_", ms=12, mew=2, ls="",
                                      label="paper (AI2-THOR)")),
                          (gx, Patch(color="tab:red", alpha=0.6, label="paper (AI2-THOR)"))):
        a.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
        a.grid(axis="y", alpha=0.3)
        a.legend(handles=[*here, paper_mark], fontsize=8, loc="lower left",
                 bbox_to_anchor=(0, 1.01), ncol=2, frameon=False)  # above the bars
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


def frames_series(rows: Iterable[str]) -> dict[tuple[str, str], list[tuple[int, str]]]:
    """The rows of the frames table by (method, task-count suffix): (frames, row), shortest
    first: each series is one training set, its lengths compared step by step."""
    out: dict[tuple[str, str], list[tuple[int, str]]] = {}
    for row in rows:
        m = FRAMES_ROW.match(row)
        if m:
            out.setdefault((m["method"], m["tasks"]), []).append((int(m["frames"]), row))
    return {k: sorted(v) for k, v in out.items()}


def plot_frames(gains: dict[str, dict[str, Any]], png: Path) -> Path:
    """AP50 gain over single-frame against the number of frames (paper Table 4): each method
    and training set here with its paired-bootstrap 95 % interval over tasks (``gains``: the
    test split's rows of :func:`gain_tables`), the paper's dashed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.8, 3.9), dpi=110)
    colours = {"interactron": "tab:red", "multi-frame": "tab:orange"}
    lengths = {5, 7, 9}
    for k, ((method, tasks), series) in enumerate(frames_series(gains).items()):
        ci = [gains[r]["gain"]["AP50"] for _, r in series]
        xs = [n + 0.06 * (k - 1.5) for n, _ in series]  # side by side, not on top
        lengths |= {n for n, _ in series}
        ax.errorbar(xs, [100 * c["gain"] for c in ci],
                    yerr=[[100 * (c["gain"] - c["lo"]) for c in ci],
                          [100 * (c["hi"] - c["gain"]) for c in ci]],
                    fmt="o-" if tasks else "D", capsize=3, alpha=1.0 if tasks else 0.6,
                    color=colours.get(method, "tab:grey"),
                    label=f"{method} (here{tasks or ', all tasks'})")
    base = PAPER["single-frame"]["AP50"]
    for method, colour in colours.items():
        paper = sorted((n, 100 * (PAPER_AP50[f"{method} ({n} frames)"] - base))
                       for n in (5, 7, 9))
        ax.plot(*zip(*paper, strict=True), "s--", color=colour, alpha=0.4,
                label=f"{method} (paper)")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xticks(sorted(lengths))
    ax.set_xlabel("frames (1 + actions)")
    ax.set_ylabel("AP50 gain over single-frame (points)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png


SCENES = {"alt": "the alt appearance domain (Table 2's transfer: the test tasks rendered "
                "in the other domain)",
          "test": "the test split (scenes of the test split, as in the tables above)",
          "val": "the validation scenes (used to choose hyper-parameters and checkpoints)",
          "holdout": "the held-out scenes (used by nothing but this report)"}
LADDER = ("single-frame", "multi-frame", "interactron-rand", "interactron")  # Table 1's order


def matched(scenes: dict[str, dict[str, list[dict[str, Any]]]], stores: dict[str, Any]
            ) -> dict[str, dict[str, list[Any]]]:
    """split -> row -> each seed's :class:`~interactron.stats.Matches` on the test tasks of
    ``stores[split]``: made once a row, so every interval that reads it shares its kept
    resamples."""
    from interactron.stats import Matches

    out = {}
    for split, rows in scenes.items():
        gt = json.loads(stores[split].coco_path("test_frame0").read_text())
        out[split] = {row: [Matches(gt, r["results"]) for r in seeds] for row, seeds in
                      rows.items()}
    return out


def gain_tables(scenes: dict[str, dict[str, list[dict[str, Any]]]],
                matches: dict[str, dict[str, list[Any]]], resamples: int = 1000,
                steps: tuple[str, list[tuple[str, str]]] | None = None
                ) -> tuple[list[str], dict[str, Any]]:
    """Per split of ``scenes`` (row -> each seed's metrics): every row's AP50 (mean ± std
    over seeds) and its gains over single-frame with paired-bootstrap 95 % intervals over
    tasks (``matches``: those rows from :func:`matched`), then the steps (``steps``: a title
    and (lower, higher) row pairs; default Table 1's ladder); markdown lines and the
    numbers."""
    from interactron.stats import interval_text, paired_bootstrap

    lines, numbers = [], {}
    for split, rows in scenes.items():
        base = matches[split]["single-frame"]
        n_tasks = len(base[0].image_ids)
        lines += [f"### On {SCENES.get(split, split)}: {n_tasks} tasks", "",
                  "| row | seeds | AP50 | AP50 gain | AP gain | AP75 gain |", "|---" * 6 + "|"]
        numbers[split] = {}
        for row, seeds in rows.items():
            ap50 = np.array([r["AP50"] for r in seeds])
            ci = (paired_bootstrap(matches[split][row], base, resamples)
                  if row != "single-frame" else None)
            numbers[split][row] = {"seeds": len(seeds), "AP50": float(ap50.mean()),
                                   "AP50_std": float(ap50.std()), "gain": ci}
            cells = ["–"] * 3 if ci is None else [interval_text(ci[k]) for k in
                                                  ("AP50", "AP", "AP75")]
            lines.append(f"| {row} | {len(seeds)} | {ap50.mean():.3f} ± {ap50.std():.3f} | "
                         + " | ".join(cells) + " |")
        title, pairs = steps or ("Table 1's ladder", list(itertools.pairwise(
            [r for r in LADDER if r in rows])))
        lines += ["", f"{title}, one step at a time (AP50 points, paired-bootstrap 95 % "
                  "interval over tasks; a step holds when its interval excludes 0 and it "
                  "exceeds the larger seed std):", ""]
        for lo_row, hi_row in pairs:
            ci = paired_bootstrap(matches[split][hi_row], matches[split][lo_row],
                                  resamples)["AP50"]
            noise = max(numbers[split][hi_row]["AP50_std"], numbers[split][lo_row]["AP50_std"])
            verdict = ("holds" if ci["lo"] > 0 and ci["gain"] > noise else
                       "does NOT hold" if ci["hi"] < 0 and -ci["gain"] > noise else "tie")
            numbers[split][f"{hi_row} > {lo_row}"] = {**ci, "verdict": verdict}
            lines.append(f"- {hi_row} > {lo_row}: {interval_text(ci)} (seed std "
                         f"{100 * noise:.1f}): **{verdict}**")
        lines.append("")
    return lines, numbers


HEADROOM_TEXT = (
    "Ceilings that read labels no method sees (`interactron.experiments.ceilings`), with the "
    "first seed's runs: θ stepped along each task's *true* frame-0 gradient at the test-time α "
    "(one step, "
    "and three of α/3); the premise (P): θ stepped along the true gradient of a random "
    "walk's *later* frames with their own labels, frame 0's never read (one and three steps, "
    "α chosen on the validation scenes: what a learned loss stands in for, made perfect); "
    "θ fine-tuned on the training tasks' frame 0 with no adaptation (what "
    "training on task data alone gives); each trained method after a perfect explorer (each "
    "task's trajectory that reaches the most of the frozen detector's misses). A frame-0 "
    "object is *missed* when the frozen detector has no same-class detection of it (IoU ≥ 0.5, "
    "score ≥ 0.3); a trajectory *reaches* it when a later frame shows it 1.5× larger or the "
    "detector finds it there. Gains are over the single-frame detector on the same tasks, "
    "with their paired-bootstrap 95 % interval over tasks.")


def headroom_tables(study: Any, matches: dict[str, dict[str, list[Any]]],
                    resamples: int = 1000) -> tuple[list[str], dict[str, Any]]:
    """Per split of ``study.headrooms``: the ceilings' AP50 and gains over single-frame
    (``matches``: the study's rows from :func:`matched`), then the policy reach; markdown
    lines and the numbers."""
    from interactron.stats import Matches, interval_text, paired_bootstrap

    lines, numbers = ["## Headroom: what the ingredients allow", "", HEADROOM_TEXT, ""], {}
    for split, h in study.headrooms.items():
        gt = json.loads(study.scene_stores[split].coco_path("test_frame0").read_text())
        base = matches[split]["single-frame"][0]
        lines += [f"### On {SCENES.get(split, split)}", "",
                  "| ceiling | AP50 | AP50 gain | AP gain | AP75 gain |", "|---" * 5 + "|"]
        numbers[split] = {"rows": {}, "reach": h["reach"]}
        for m in h["rows"]:
            row = m["row"]
            ci = paired_bootstrap(Matches(gt, m["results"]), base, resamples)
            numbers[split]["rows"][row] = {"AP50": m["AP50"], "gain": ci}
            lines.append(f"| {row} | {m['AP50']:.3f} | " + " | ".join(
                interval_text(ci[k]) for k in ("AP50", "AP", "AP75")) + " |")
        r = h["reach"]
        lines += ["", f"Policy reach: {r['objects']} frame-0 objects, {r['missed']} of them "
                  f"({100 * r['missed'] / max(r['objects'], 1):.0f} %) missed by the frozen "
                  "detector.", "", "| trajectories | misses reached | objects seen 1.5× larger "
                  "| misses reached over random (points, 95 % interval over tasks) |",
                  "|---|---|---|---|"]
        for p in r["rows"]:
            over = p.get("over_random")
            cell = "–" if over is None else interval_text(over)
            lines.append(f"| {p['policy']} | {100 * p['missed_reached']:.1f} % | "
                         f"{100 * p['seen_larger']:.1f} % | {cell} |")
        lines.append("")
    return lines, numbers


def plot_headroom(scenes: dict[str, Any], headroom: dict[str, Any], png: Path) -> Path:
    """One panel a set of scenes: each trained row's AP50 gain over single-frame and each
    ceiling's, with their paired-bootstrap 95 % intervals over tasks (``scenes`` and
    ``headroom``: the numbers of :func:`gain_tables` and :func:`headroom_tables`)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    splits = [k for k in headroom if k in scenes]
    fig, axes = plt.subplots(1, len(splits), figsize=(5.2 * len(splits), 4.2), dpi=110,
                             sharey=True, squeeze=False)
    for ax, split in zip(axes[0], splits, strict=True):
        rows = [(r, v["gain"]["AP50"], "tab:blue") for r, v in scenes[split].items()
                if v.get("gain") is not None and " > " not in r]
        rows += [(r, v["gain"]["AP50"], "tab:grey") for r, v in headroom[split]["rows"].items()]
        y = np.arange(len(rows))[::-1]
        gains = np.array([100 * g["gain"] for _, g, _ in rows])
        err = np.array([[100 * (g["gain"] - g["lo"]) for _, g, _ in rows],
                        [100 * (g["hi"] - g["gain"]) for _, g, _ in rows]])
        ax.barh(y, gains, xerr=err, color=[c for *_, c in rows], capsize=2)
        ax.axvline(0, color="black", lw=0.8)
        ax.set_yticks(y, [r for r, _, _ in rows], fontsize=7)
        ax.set_title(SCENES.get(split, split).split(" (")[0], fontsize=9)
        ax.grid(axis="x", alpha=0.3)
    fig.supxlabel("AP50 gain over single-frame, points (paired-bootstrap 95 % interval over "
                  "tasks)", fontsize=9)
    from matplotlib.patches import Patch

    fig.legend(handles=[Patch(color="tab:blue", label="rows of the study"),
                        Patch(color="tab:grey", label="ceilings (read labels)")],
               loc="upper right", fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.savefig(png)
    plt.close(fig)
    return png


def row_matches(scenes: dict[str, dict[str, list[Any]]], alt: dict[str, dict[str, list[Any]]]
                ) -> Callable[[str, str], list[Any] | None]:
    """``matches(table, row)`` for :func:`claims`: a row's seeds matched task by task on the
    test split (``scenes["test"]``; Table 2's on the alt domain's tasks, ``alt["alt"]``);
    None where it was not scored so."""
    test, transfer = scenes.get("test", {}), alt.get("alt", {})

    def matches(table: str, row: str) -> list[Any] | None:
        if table == "transfer":  # its frozen-detector row is the alt gains' base
            return transfer.get("single-frame" if row == "single-frame (default domain)"
                                else row)
        return test.get(row)

    return matches


def write_study(study: Any, out: Path, strips: list[Path]) -> Path:
    """report.md, results.json and the figures of a ``reproduce`` study under ``out``, with
    ``strips``: pictures of live episodes (in ``out``) to show."""
    import datetime
    import os
    import platform

    import torch

    out.mkdir(parents=True, exist_ok=True)
    s = {t: summarise(rows) for t, rows in study.rows.items()}
    budget = study.stage_table()
    data = {"summary": s, "rows": study.rows, "budget": budget, "paper": PAPER,
            "paper_ablations": PAPER_AP50, "paper_transfer": PAPER_TRANSFER}
    scenes = getattr(study, "scenes", {})
    transfer = getattr(study, "transfer_scenes", {})
    scene_matches = matched(scenes, study.scene_stores) if scenes else {}
    alt_matches = matched(transfer, {"alt": study.transfer_store}) if transfer else {}
    figures = [plot_bars(s, out / "ap50.png").name]
    if has_logs(study.out):  # runs copied from the shipped checkpoints have no log
        figures.append(plot_curves(study.out, out / "curves.png").name)
    figures += [p.name for p in strips]
    main = s["main"]
    gap = 100 * (main["interactron"]["AP50"] - main["single-frame"]["AP50"])
    paper_gap = 100 * (PAPER["interactron"]["AP50"] - PAPER["single-frame"]["AP50"])
    command = (f"interactron reproduce --preset {study.preset} --seeds {len(study.seeds)} "
               f"--out {study.out}"
               + (f" --data {study.data}" if getattr(study, "data", None) is not None else "")
               + ("" if getattr(study, "shipped", True) else " --no-shipped")
               + "".join(f" --{flag} {value}" for flag, value in getattr(
                   study, "frames_flags", lambda: [])())
               + (f" --ablations {','.join(study.ablations)}" if study.ablations else ""))
    verdicts = claims(s, row_matches(scene_matches, alt_matches))
    held = sum("holds here" in v for v in verdicts)
    ties = sum("tie" in v for v in verdicts)
    total = sum(b["minutes"] or 0 for b in budget)
    lines = [f"# Interactron on the embedded benchmark: preset `{study.preset}`", "",
             f"Command: `{command}`  ",
             f"Date: {datetime.date.today().isoformat()}; machine: {platform.machine()}, "
             f"{os.cpu_count()} CPUs, no GPU; torch {torch.__version__}.", "",
             "AP metrics of the detections on frame 0 of every test task (mean ± std over "
             "seeds where there are several). Paper numbers are AI2-THOR's (DETR-R50, 300 px); "
             "this benchmark is a much smaller detector in an embedded simulator, so compare "
             "orderings and gaps, not values.", ""]
    if study.preset in TOY:
        lines += [TOY[study.preset], ""]
    for table in TABLES:
        if table in s:
            lines += [table_markdown(table, s[table], main if table != "main" else {}), ""]
    if scenes:
        scene_lines, data["scenes"] = gain_tables(scenes, scene_matches)
        lines += ["## Gains with their uncertainty, on scenes nobody tuned on", "",
                  "Each gain is over the single-frame detector on the same tasks, the mean "
                  "over seeds, with its paired-bootstrap 95 % interval over tasks (1000 task "
                  "resamples; every seed scored on the same resample). The seed std is beside "
                  "the AP50. A gain whose interval holds 0 is a tie.", "", *scene_lines]
    if transfer:
        alt_lines, data["transfer_gains"] = gain_tables(transfer, alt_matches)
        lines += ["## Gains in the alt appearance domain", "",
                  "Table 2's rows as gains over the frozen detector on the same alt-domain "
                  "tasks, with their paired-bootstrap 95 % intervals over tasks.", "",
                  *alt_lines]
    frames = getattr(study, "frames_scenes", {})
    if frames:
        pairs = [p for series in frames_series(frames["test"]).values()
                 for p in itertools.pairwise(r for _, r in series)]
        frame_lines, data["frames_gains"] = gain_tables(
            frames, matched(frames, {"test": study.scene_stores["test"]}),
            steps=("Longer trajectories", pairs))
        lines += ["## Gains with more frames", "",
                  "Table 4's rows as gains over the frozen detector on the test tasks, with "
                  "their paired-bootstrap 95 % intervals over tasks (the mean over seeds, "
                  "every seed scored on the same resample), then "
                  "each method's longer trajectories against its shorter ones trained on the "
                  "same tasks.", "", *frame_lines]
        figures.insert(1, plot_frames(data["frames_gains"]["test"], out / "frames.png").name)
    if getattr(study, "headrooms", None):
        head_lines, data["headroom"] = headroom_tables(study, scene_matches)
        png = plot_headroom(data["scenes"], data["headroom"], out / "headroom.png")
        lines += [*head_lines, f"![The study's gains beside the ceilings]({png.name})", ""]
    (out / "results.json").write_text(json.dumps(data, indent=1))
    lines += ["## Where this benchmark agrees with the paper", "",
              f"Interactron − single-frame AP50 gap: {gap:+.1f} points (paper: "
              f"{paper_gap:+.1f}). Of the paper's orderings checked here, {held} of "
              f"{len(verdicts)} hold and {ties} are ties (a difference within the larger "
              f"seed std, under {TIE}, or with a paired-bootstrap interval over the test "
              "tasks that holds 0):", "", *verdicts, ""]
    if study.preset in TOY:
        lines[-1:] = ["", "(The smoke preset's metrics mean nothing: that these orderings do "
                      "not hold there is expected.)", ""]
    lines += ["## Figures", "", *[f"![{f}]({f})" for f in figures], ""]
    lines += ["## Budget", "", "| stage | this run | minutes | made |", "|---|---|---|---|"]
    for b in budget:
        minutes = "–" if b["minutes"] is None else f"{b['minutes']:.1f}"
        lines.append(f"| {b['stage']} | {b['status']} | {minutes} | {b['made'] or '–'} |")
    unit = "minute" if round(total) == 1 else "minutes"
    lines += ["", f"Total of the stages' own times: {total:.0f} {unit} "
              "(cached stages count the time they took when they were made).", ""]
    (out / "report.md").write_text("\n".join(lines))
    return out
