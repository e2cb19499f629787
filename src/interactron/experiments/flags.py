"""The command-line flags every experiment shares.

Each experiment builds its parser with :func:`parser`, naming the shared flags it takes
(the same spelling, meaning and default everywhere) and adding its own; :func:`setup` then
applies ``--threads`` and checks ``--out`` as the commands check theirs
(:func:`interactron.verify.check_output`), before any work. Results go to ``--out``
(default: ``runs/experiments/<experiment>/<the scored store's name>.json``; ``--findings``:
the findings page's copy under ``docs/results/``, see :mod:`interactron.experiments.results`).
Bad input, a damaged file and a failed read or write end an experiment in one line
(:func:`one_line`), as they end a command.
"""

from __future__ import annotations

import argparse
import sys
import types
from pathlib import Path
from typing import Any

import torch

from interactron.experiments.results import result_path, run_path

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
                      "help": "the result's JSON (default: runs/experiments/EXPERIMENT/"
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
    if "out" in shared:
        ap.add_argument("--findings", action="store_true",
                        help="refresh the findings page's copy of the result (docs/results/"
                             "EXPERIMENT/STORE.json, tracked in git) instead of writing it "
                             "under runs/experiments/")
    ap.set_defaults(experiment=experiment)
    return ap


class FlagError(ValueError):
    """A flag's value that an experiment cannot use, said in one line with the fix."""


def comma_choices(text: str, allowed: tuple[str, ...], flag: str) -> set[str]:
    """The comma list ``text`` of a ``flag``, refused unless each item is one of
    ``allowed`` (an unknown one would measure nothing and still write a result)."""
    items = {item.strip() for item in text.split(",") if item.strip()}
    unknown = sorted(items - set(allowed))
    if unknown or not items:
        what = f"no part {unknown[0]!r}" if unknown else "give at least one"
        raise FlagError(f"{flag}: {what}; choose among {', '.join(allowed)} (comma-separated)")
    return items


def one_line(exc: BaseException) -> str | None:
    """The line an experiment ends with for ``exc`` where it means bad input, a damaged file
    or a failed read or write (the errors the commands report so); None for anything else,
    a bug, whose traceback is shown."""
    from interactron.cli import USER_ERRORS

    if isinstance(exc, OSError):
        return f"{exc.filename or ''}: {exc.strerror or exc}".lstrip(": ")
    user = tuple(getattr(sys.modules[m], name) for m, names in USER_ERRORS.items()
                 if m in sys.modules for name in names)
    return str(exc) if isinstance(exc, (FlagError, *user)) else None


def _excepthook(kind: type[BaseException], exc: BaseException,
                tb: types.TracebackType | None) -> None:
    """``python -m interactron.experiments.NAME``'s uncaught errors: :func:`one_line`'s, else
    the traceback."""
    line = one_line(exc)
    if line is None:
        sys.__excepthook__(kind, exc, tb)
    else:
        print(f"error: {line}", file=sys.stderr)


def _inputs(args: argparse.Namespace) -> dict[str, str]:
    """Every flag but ``--out`` whose value (or one of whose values) names an existing path:
    what the experiment reads, which its output must not write over."""
    found = {}
    for key, value in vars(args).items():
        values = value if isinstance(value, list | tuple) else [value]
        for i, v in enumerate(values):
            if key != "out" and isinstance(v, str | Path) and str(v) and Path(v).exists():
                found[f"--{key.replace('_', '-')}" + (f" [{i}]" if len(values) > 1 else "")] \
                    = str(v)
    return found


def _check_out(args: argparse.Namespace, path: Path) -> None:
    """Refuse ``path`` as the output of ``args.experiment`` as a command's ``--out`` is."""
    from interactron.verify import check_output

    if getattr(args, "findings", False) and getattr(args, "out", None) is not None:
        raise FlagError("--out and --findings both name where the result goes; give one")
    check_output(path, f"the {args.experiment} experiment", inputs=_inputs(args))


def setup(args: argparse.Namespace) -> argparse.Namespace:
    """Apply the shared flags that set up the process (``--threads``) and check ``--out``,
    before any work; errors that mean bad input end the process in one line."""
    sys.excepthook = _excepthook
    torch.set_num_threads(getattr(args, "threads", 1))
    if getattr(args, "out", None) is not None:
        _check_out(args, Path(args.out))
    return args


def out_path(args: argparse.Namespace, name: str | Path) -> Path:
    """``--out``, or runs/experiments/EXPERIMENT/NAME.json, or with ``--findings`` the
    findings' copy docs/results/EXPERIMENT/NAME.json (``name``: a store's folder name is
    taken from a store path); checked as :func:`setup` checks ``--out``."""
    if getattr(args, "out", None) is not None:
        path = Path(args.out)
    elif getattr(args, "findings", False):
        path = result_path(args.experiment, Path(name).name)
    else:
        path = run_path(args.experiment, Path(name).name)
    _check_out(args, path)
    return path
