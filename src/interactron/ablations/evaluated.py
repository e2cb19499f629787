"""The ablations that train nothing: a checkpoint the main stages made, evaluated as another
method (a test-time baseline) or without its adaptation, one row a seed."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from interactron.reproduce import Main, Study, run_key


@dataclasses.dataclass(frozen=True)
class Evaluated:
    """Row ``row`` of ``table``: the run of the trained method ``start`` (None: the study's
    detector) evaluated as ``as_method`` (None: as itself), adapting at test time or not."""

    name: str
    table: str
    row: str
    start: str | None
    as_method: str | None
    adapt: bool
    seeded: bool = dataclasses.field(default=True, init=False)  # beside each seed's main rows

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Evaluate the checkpoint at each seed on the test tasks, then score it everywhere."""
        for seed in seeds:
            if self.start is None:
                checkpoint, ident = Path(study.cfg.train.detector), main.digest
            else:
                checkpoint = main.runs[self.start, seed]
                ident = run_key(checkpoint, self.start)
            study.add(self.table, self.row, study.evaluation(
                f"evaluate {self.row}, seed{seed}",
                study.out / "evals" / self.name / f"seed{seed}.json",
                study.eval_key(self.name, ident, seed),
                lambda c=checkpoint, s=seed: study.evaluate(c, main.store, s, self.as_method,
                                                            self.adapt)))
            study.score(self.row, checkpoint, (self.name, ident), seed, self.as_method,
                        self.adapt)
