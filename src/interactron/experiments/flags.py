"""The command-line flags every experiment shares.

Each experiment builds its parser with :func:`parser`, naming the shared flags it takes
(the same spelling, meaning and default everywhere) and adding its own; :func:`setup` then
applies ``--threads``. Results go to ``--out`` (default: ``docs/results/<experiment>/<the
scored store's name>.json``, see :mod:`interactron.experiments.results`).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch

from interactron.experiments.results import result_path

DETECTOR = "checkpoints/cpu/detector"  # the shipped frozen detector
SHARED: dict[str, tuple[str, dict[str, Any]]] = {
    "config": ("--config", {"default": "configs/cpu.yaml", "help": "the preset's config"}),
    "store": ("--store", {"default": "data/cpu_val",
                          "help": "the store scored on, its test split (default: the "
                                  "validation scenes)"}),
    "detector": ("--detector", {"default": DETECTOR,
                                "help": "the frozen detector (gains are over it)"}),
    "run": ("--run", {"nargs": "+", "default": [], "metavar": "RUN",
                      "help": "trained runs (checkpoint folders)"}),
    "out": ("--out", {"type": Path, "default": None,
                      "help": "the result's JSON (default: docs/results/EXPERIMENT/"
                              "STORE.json)"}),
    "seed": ("--seed", {"type": int, "default": 0, "help": "seed of the random draws"}),
    "threads": ("--threads", {"type": int, "default": 1, "help": "torch threads"}),
    "tasks": ("--tasks", {"type": int, "default": 0,
                          "help": "the first N tasks only (0: all)"}),
    "resamples": ("--resamples", {"type": int, "default": 1000,
                                  "help": "paired-bootstrap task resamples"}),
}


def parser(experiment: str, doc: str, *shared: str, **defaults: Any) -> argparse.ArgumentParser:
    """The parser of ``experiment`` (its module docstring ``doc`` as help) with the
    ``shared`` flags of :data:`SHARED`; ``defaults``: another default for some of them
    (``required=True`` for a flag is ``{name}=...``)."""
    if set(defaults) - set(shared):
        raise ValueError(f"defaults for flags {experiment} does not take: "
                         f"{', '.join(sorted(set(defaults) - set(shared)))}")
    summary, _, rest = doc.partition("\n\n")
    ap = argparse.ArgumentParser(prog=f"python -m interactron.experiments {experiment}",
                                 description=" ".join(summary.split()), epilog=rest,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in shared:
        flag, options = SHARED[name]
        options = dict(options)
        if name in defaults:
            if defaults[name] is ...:
                options.pop("default")
                options["required"] = True
            else:
                options["default"] = defaults[name]
        ap.add_argument(flag, **options)
    ap.set_defaults(experiment=experiment)
    return ap


def setup(args: argparse.Namespace) -> argparse.Namespace:
    """Apply the shared flags that set up the process (``--threads``)."""
    torch.set_num_threads(getattr(args, "threads", 1))
    return args


def out_path(args: argparse.Namespace, name: str | Path) -> Path:
    """``--out``, or docs/results/EXPERIMENT/NAME.json (``name``: a store's folder name is
    taken from a store path)."""
    if getattr(args, "out", None) is not None:
        return Path(args.out)
    return result_path(args.experiment, Path(name).name)
