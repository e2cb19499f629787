"""The named departures from the paper's form (:data:`LEVERS`), one at a time, each on the
method it changes: what each option buys."""

from __future__ import annotations

from interactron.reproduce import Main, Study, run_key, slug, variant

LEVERS = {  # the named options that beat the paper's form, each alone: (method, sections)
    "view prior (the view teacher's loss added to the learned loss)": (
        "interactron-rand", {"options": {"view_prior": 0.1}}),
    # the policy's: the learned policy reached more misses than random with it (shared world)
    "reach policy (P_exp from the misses each trajectory reaches, not IFGA)": (
        "interactron", {"options": {"trajectory_cost": "reach"}}),
}


class Levers:
    """One run a lever, at the study's first seed, scored like the main rows."""

    name, table, seeded = "levers", "levers", False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Train each lever's run and score it on every split."""
        seed = seeds[0]
        for lever, (method, sections) in LEVERS.items():
            cs = variant(study.cfg, seed=seed, **sections)
            run = study.out / "ablations" / self.name / slug(lever) / f"seed{seed}"
            row = f"{method}, {lever}"
            study.add(self.table, row, study.train(cs, method, run, f"train {row}",
                                                   main.digest))
            study.score(row, run, run_key(run, method), seed)


ABLATION = Levers()
