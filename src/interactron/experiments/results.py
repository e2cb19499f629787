"""The one JSON form of an experiment's result, and where it is written.

A result names what produced it (the experiment, its command line, the git commit and a
digest of the config it ran with), the stores it read, and its rows: one measured figure
each, a gain with its interval where there is one. Extra keys of a row (``seeds``, ``option``,
``commit``: the commit a row was measured at when it differs from the result's) are kept as
they are. Results go to ``runs/experiments/<experiment>/<name>.json`` (:func:`run_path`);
the findings page's copies, tracked in git, live under ``docs/results/`` (:func:`result_path`)
and are written there only when asked (an experiment's ``--findings``).
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, TypedDict

from interactron.stats import interval_text

RESULTS = Path("docs") / "results"  # relative to the checkout, like the stores' defaults
RUNS = Path("runs") / "experiments"  # where a result goes unless the findings are refreshed
FIELDS = ("experiment", "command", "commit", "config_digest", "stores", "rows")
ROW_FIELDS = ("name", "set", "metric", "value", "ci_low", "ci_high")


class Row(TypedDict):
    """One measured figure: ``value`` of ``metric`` for ``name`` on the scenes ``set``
    (``ci_low``/``ci_high``: its 95 % interval, None where there is none). A row may hold more
    keys (see the module docstring)."""

    name: str
    set: str
    metric: str
    value: float
    ci_low: float | None
    ci_high: float | None


@dataclass
class Result:
    """An experiment's output: provenance, stores and rows (see the module docstring)."""

    experiment: str
    command: list[str]
    commit: str
    config_digest: str | None
    stores: list[str]
    rows: list[Row] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # anything else the experiment keeps

    def to_json(self) -> str:
        """The result as indented JSON (the form :func:`read_result` reads)."""
        return json.dumps(asdict(self), indent=1, ensure_ascii=False) + "\n"

    @classmethod
    def from_json(cls, text: str, source: str = "<result>") -> Result:
        """A result from its JSON; a missing field or a row without its keys is refused."""
        data = json.loads(text)
        missing = [k for k in FIELDS if k not in data]
        if missing:
            raise ValueError(f"{source}: not an experiment result (no {', '.join(missing)}); "
                             "write it with interactron.experiments.results.write_result")
        for i, row in enumerate(data["rows"]):
            lacks = [k for k in ROW_FIELDS if k not in row]
            if lacks:
                raise ValueError(f"{source}: row {i} lacks {', '.join(sorted(lacks))}")
        return cls(**{k: data[k] for k in FIELDS}, extra=data.get("extra", {}))


def row(name: str, set_: str, metric: str, value: float, ci: tuple[float, float] | None = None,
        **extra: Any) -> Row:
    """A :class:`Row`; ``ci``: the interval (low, high), None where there is none."""
    lo, hi = ci if ci is not None else (None, None)
    return {"name": name, "set": set_, "metric": metric, "value": float(value),
            "ci_low": None if lo is None else float(lo),
            "ci_high": None if hi is None else float(hi), **extra}  # type: ignore[typeddict-item]


def gain_rows(name: str, set_: str, gains: dict[str, dict[str, float]], **extra: Any
              ) -> list[Row]:
    """Rows of a paired bootstrap's gains (:func:`interactron.stats.paired_bootstrap`), one a
    metric, in points: ``<metric> gain``."""
    return [row(name, set_, f"{m} gain", 100 * g["gain"], (100 * g["lo"], 100 * g["hi"]),
                **extra) for m, g in gains.items()]


def gain_text(gains: dict[str, dict[str, float]]) -> str:
    """AP50, AP and AP75 gains of a paired bootstrap with their intervals, for a printed line."""
    return "  ".join(f"{m} {interval_text(gains[m])}" for m in ("AP50", "AP", "AP75"))


def git_commit() -> str:
    """The commit of the checkout this runs in (``+`` when tracked files have uncommitted
    changes; ``unknown`` outside git)."""
    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True,
                              check=True).stdout.strip()
    try:
        head = git("rev-parse", "--short", "HEAD")
        return head + ("+" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def config_digest(config: dict[str, Any] | None) -> str | None:
    """A short digest of a config's plain-data form (None: the experiment has none)."""
    if config is None:
        return None
    text = json.dumps(config, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def new_result(experiment: str, stores: list[str | Path], config: dict[str, Any] | None = None,
               rows: list[Row] | None = None, **extra: Any) -> Result:
    """A result of this process: its command line and the checkout's commit filled in."""
    return Result(experiment, ["python", "-m", f"interactron.experiments.{experiment}",
                               *sys.argv[1:]], git_commit(), config_digest(config),
                  [str(s) for s in stores], list(rows or []), dict(extra))


def result_path(experiment: str, name: str) -> Path:
    """Where the result ``name`` of ``experiment`` lives: docs/results/EXPERIMENT/NAME.json
    (the folder spelt with dashes, as the pages link it: view_ceiling -> view-ceiling)."""
    return RESULTS / experiment.replace("_", "-") / f"{name}.json"


def run_path(experiment: str, name: str) -> Path:
    """Where an experiment writes its result ``name`` unless told otherwise:
    runs/experiments/EXPERIMENT/NAME.json (spelt as :func:`result_path`), outside git."""
    return RUNS / experiment.replace("_", "-") / f"{name}.json"


def write_result(result: Result, out: str | Path | None = None, name: str = "result") -> Path:
    """Write ``result`` to ``out`` (default: :func:`run_path`), folders made as needed."""
    path = Path(out) if out is not None else run_path(result.experiment, name)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(result.to_json())
    return path


def read_result(path: str | Path) -> Result:
    """A result written by :func:`write_result`."""
    return Result.from_json(Path(path).read_text(), str(path))
