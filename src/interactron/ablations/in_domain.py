"""The in-domain controls (methods/in_domain.py): θ, or the whole decoder and heads, trained
on the training tasks with the plain detection loss at the methods' budget and no adaptation;
what training on the task data alone is worth beside adaptation."""

from __future__ import annotations

from interactron.reproduce import Main, Study, run_key, slug, variant

IN_DOMAIN = {  # the rows: what θ trains on, which θ
    "in-domain, frame 0": {"train": {"in_domain_frames": "first"}},
    "in-domain, trajectory": {"train": {"in_domain_frames": "trajectory"}},
    "in-domain, frame 0, decoder + heads": {"train": {"in_domain_frames": "first"},
                                            "adapt": {"theta": "decoder_and_heads"}},
    "in-domain, trajectory, decoder + heads": {"train": {"in_domain_frames": "trajectory"},
                                               "adapt": {"theta": "decoder_and_heads"}},
}


class InDomain:
    """Every row of :data:`IN_DOMAIN` at every seed."""

    name, table, seeded = "in-domain", "in-domain", False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Train each control and score it on every split."""
        for seed in seeds:
            for row, sections in IN_DOMAIN.items():
                cs = variant(study.cfg, seed=seed, **sections)
                run = study.out / "ablations" / self.name / slug(row) / f"seed{seed}"
                study.add(self.table, row, study.train(cs, self.name, run,
                                                       f"train {row} seed{seed}", main.digest))
                study.score(row, run, run_key(run, self.name), seed)


ABLATION = InDomain()
