"""Interactron-Rand trained and tested with every frame replaced by the first: what the
other views bring beyond more steps on the same image."""

from __future__ import annotations

from interactron.reproduce import Main, Study, run_key, variant

METHOD = "interactron-rand"
ROW = f"{METHOD} (repeated first frame)"


class RepeatedFirstFrame:
    """One run, at the study's first seed, in the "repeated" table."""

    name, table, seeded = "repeated-first-frame", "repeated", False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Train the run (its folder says seed0 whatever the first seed), then score it."""
        cs = variant(study.cfg, seed=seeds[0], adapt={"repeat_first_frame": True})
        run = study.out / "ablations" / self.name / METHOD / "seed0"
        study.add(self.table, ROW, study.train(cs, METHOD, run,
                                               f"train {METHOD}, repeated first frame",
                                               main.digest))
        study.score(ROW, run, run_key(run, METHOD), seeds[0])


ABLATION = RepeatedFirstFrame()
