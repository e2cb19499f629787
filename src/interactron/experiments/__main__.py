"""``python -m interactron.experiments NAME ...`` runs the experiment NAME."""

from __future__ import annotations

import importlib
import sys

from interactron.experiments import EXPERIMENTS
from interactron.experiments.flags import one_line


def main(argv: list[str] | None = None) -> int:
    """Run the experiment named by the first argument with the rest; none or --help: the
    list of experiments. An error that means bad input ends it in one line, exit code 2."""
    argv = sys.argv[1:] if argv is None else argv
    listing = "experiments:\n" + "\n".join(f"  {k:20s} {v}" for k, v in EXPERIMENTS.items())
    if not argv or argv[0] in ("-h", "--help"):
        print("usage: python -m interactron.experiments NAME [--help | ARGS ...]\n" + listing)
        return 0 if argv else 2
    name = argv[0].replace("-", "_")
    if name not in EXPERIMENTS:
        print(f"no experiment {argv[0]!r}; choose one of: {', '.join(EXPERIMENTS)}",
              file=sys.stderr)
        return 2
    module = importlib.import_module(f"interactron.experiments.{name}")
    sys.argv = [f"python -m interactron.experiments {name}", *argv[1:]]
    try:
        module.main(argv[1:])
    except Exception as exc:
        line = one_line(exc)
        if line is None:
            raise
        print(f"error: {line}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
