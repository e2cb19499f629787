"""The three sets of scenes every score is reported on, and the ``interactron`` command line
that trains and evaluates on them (the experiments that drive whole runs: ``lever``,
``unseen_scenes``, ``more_scenes``).

``val`` is the validation store (scenes 120-139, the one that chooses), ``holdout`` the
held-out one (140-159, never used for a choice), ``test`` the test split of the preset's
store (100-119, the paper's table).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

from interactron.experiments.results import Row, gain_rows, row

SCENES = {"val": ("data/cpu_val", "configs/cpu_val.yaml"),
          "holdout": ("data/cpu_holdout", "configs/cpu_holdout.yaml"),
          "test": ("data/cpu", None)}


def scene_store(scenes: str, collect: bool = True) -> tuple[str, list[str]]:
    """The store of a set of scenes (``val``: 120-139, ``holdout``: 140-159, ``test``: the
    test split of data/cpu) and the ``interactron evaluate`` flags it needs (--other-scenes
    where they are not the test split); a missing validation or held-out store is collected
    first when ``collect`` (about 5 minutes)."""
    if scenes not in SCENES:
        raise SystemExit(f"scenes are val, holdout or test, not {scenes!r}")
    store, config = SCENES[scenes]
    if config is None:
        return store, []
    if collect and not (Path(store) / "manifest.json").is_file():
        cli("collect", "-c", config)
    return store, ["--other-scenes"]


def cli(*args: str, log: Path | None = None) -> str:
    """Run the ``interactron`` CLI in this interpreter; its output (also appended to ``log``)
    is returned, and a failure stops the experiment with its last lines."""
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    res = subprocess.run([sys.executable, "-m", "interactron", *args], capture_output=True,
                         text=True, check=False, env=env)
    text = res.stdout + res.stderr
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("a") as f:
            f.write(text)
    if res.returncode != 0:
        raise SystemExit(f"interactron {' '.join(args)} failed:\n{text[-2000:]}")
    return text


def evaluate_against(checkpoint: str | Path, scenes: str, against: str | Path, out: Path,
                     *flags: str, name: str | None = None) -> tuple[dict[str, Any], list[Row]]:
    """``interactron evaluate`` of ``checkpoint`` (with ``flags``) on ``scenes`` against
    another checkpoint on the same tasks (kept as ``out`` .json and .txt; an existing ``out``
    is read, not rescored): its metrics, and rows (named ``name``, default: the checkpoint's
    folder) of its AP50 and its gains over ``against``."""
    name = name or Path(checkpoint).name
    store, other = scene_store(scenes)
    if not out.is_file():
        text = cli("evaluate", "--checkpoint", str(checkpoint), "--store", store, *other,
                   "--against", str(against), "--out", str(out), *flags)
        out.with_suffix(".txt").write_text(text)
    metrics = json.loads(out.read_text())
    over = f"{name} over {metrics['against']['method']} ({against})"
    return metrics, [row(name, scenes, "AP50", metrics["AP50"]),
                     *gain_rows(over, scenes, metrics["against"]["gain"])]
