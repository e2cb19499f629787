"""Paper Table 4: longer trajectories, whose deeper trees need a store of their own
(:func:`frames_variant`), trained for each of the study's frames seeds and scored on the
test tasks with their detections, for the gains' intervals."""

from __future__ import annotations

from interactron.config import Config
from interactron.reproduce import Main, Study, fewer_tasks, run_key, slug, store_key, variant


def frames_variant(study: Study, frames: int, seed: int = 0) -> tuple[Config, str]:
    """The config of the rows of ``frames`` frames and seed ``seed``, and their folder under
    ``ablations/``. Where the study's frames tasks (N) are below the preset's training tasks,
    the deeper stores hold their first N only (the same tasks, see
    :func:`~interactron.reproduce.fewer_tasks`), and the preset's own length is trained on
    those N too."""
    cfg, n = study.cfg, study.frames_fewer
    train = fewer_tasks(cfg, n) if n else {}
    folder = f"frames{frames}" + (f"-{n}tasks" if n else "")
    if frames == cfg.collect.depth + 1:  # the main store, its first n training tasks
        return variant(cfg, seed=seed, train=train), folder
    return variant(cfg, seed=seed, store=f"{cfg.store}-frames{frames}",
                   collect={"depth": frames - 1, "n_pretrain_frames": 0,
                            **({"n_train_tasks": n} if n else {})}, train=train), folder


class Frames:
    """The main rows at the preset's length, then each longer one. With fewer training tasks
    than the preset's, the preset's length is trained again on the same tasks for as many
    steps, so that the rows compared differ in their frames only."""

    name, table, seeded = "frames", "frames", False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Collect and cache the deeper stores, train and score every row and frames seed."""
        cfg, n, count = study.cfg, study.frames_fewer, len(study.frames_seeds)
        base, tag = cfg.collect.depth + 1, f", {n} tasks" if n else ""
        test = study.frames_scenes.setdefault("test", {})
        test["single-frame"] = study.scenes["test"]["single-frame"]
        for method in ("interactron", "multi-frame"):  # the main rows, at the preset's length
            row = f"{method} ({base} frames)"
            for metrics in study.rows["main"][method][:count]:
                study.add(self.table, row, metrics)
            test[row] = study.scenes["test"][method][:count]
        for frames in ((base,) if n else ()) + study.frames:
            st = study.scene_stores["test"]
            if frames != base:
                cs, _ = frames_variant(study, frames)
                st = study.collect(cs, f"collect {frames}-frame trees")
                study.features(st, f"feature caches, {frames}-frame trees")
            for method in ("multi-frame", "interactron"):
                row = f"{method} ({frames} frames{tag})"
                for seed in study.frames_seeds:
                    cs, folder = frames_variant(study, frames, seed)
                    run = study.out / "ablations" / folder / method / f"seed{seed}"
                    study.train(cs, method, run, f"train {row} seed{seed}", main.digest)
                    metrics = study.evaluation(
                        f"score {row} seed{seed}",
                        study.out / "evals" / self.name / slug(row) / f"seed{seed}.json",
                        study.eval_key(self.name, run_key(run, method), store_key(cs), seed,
                                       "with results"),
                        lambda run=run, st=st, seed=seed: study.evaluate(run, st, seed,
                                                                         with_results=True))
                    study.add(self.table, row,
                              {k: v for k, v in metrics.items() if k != "results"})
                    test.setdefault(row, []).append(metrics)


ABLATION = Frames()
