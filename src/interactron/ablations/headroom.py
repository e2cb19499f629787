"""The ceilings of :mod:`interactron.experiments.ceilings` on every split (the first seed's
runs): the oracle step, the premise (P) (its α chosen on the validation scenes), θ
fine-tuned on task data, a perfect explorer, policy reach."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from interactron.data.store import Store, keyed_identity
from interactron.methods import TRAINABLE
from interactron.reproduce import Main, Study, run_key, stage_key


class Headroom:
    """No table row: the ceilings of each split go to the study's ``headrooms``, which the
    report lays beside the rows' gains."""

    name, table, seeded = "headroom", None, False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Measure the ceilings on each split of the study's scene stores."""
        from interactron.data.features import build_cache
        from interactron.evaluation import open_checkpoint
        from interactron.experiments import ceilings as hr
        from interactron.methods import load_method

        cfg, seed = study.cfg, seeds[0]
        det_dir, dtype, t = Path(cfg.train.detector), cfg.train.feature_dtype, cfg.train
        trained = {m: main.runs[m, seed] for m in TRAINABLE}
        finetuned: list[Any] = []  # made once, on the first split that needs it
        premise: list[dict[int, float]] = []  # (P)'s α, chosen once on the validation scenes

        def work(split: str, st: Store) -> dict[str, Any]:
            det = load_method(det_dir, values={"adapt": {"theta": cfg.adapt.theta}})  # the frozen θ
            if not premise:
                val = study.scene_stores["val"]
                premise.append(hr.choose_premise_alphas(
                    det, val, build_cache(det.detector, det_dir, val, "test", dtype,
                                          progress=study.progress), seed))
            if not finetuned:
                train_cache = build_cache(det.detector, det_dir, Store(cfg.store), "train",
                                          dtype, progress=study.progress)
                finetuned.append(hr.finetune_theta(det, train_cache, t.epochs, t.lr_detector,
                                                   t.batch_size, t.grad_clip, cfg.seed,
                                                   study.progress))
            cache = build_cache(det.detector, det_dir, st, "test", dtype,
                                progress=study.progress)
            opened = {m: open_checkpoint(run, st, other_scenes=split != "test")
                      for m, run in trained.items()}
            return hr.measure(det, st, cache, cfg.adapt.alpha,
                              {m: (model, c) for m, (model, _, c) in opened.items()},
                              finetuned[0], seed, study.progress, premise[0])

        for split, st in study.scene_stores.items():
            key = study.eval_key("headroom", main.digest,
                                 [run_key(r, m) for m, r in trained.items()],
                                 stage_key(keyed_identity(st.manifest["identity"])),
                                 cfg.adapt.alpha, cfg.adapt.theta, t.epochs, t.lr_detector,
                                 t.batch_size, t.grad_clip, seed, ("premise", hr.STEP_ALPHAS))
            study.headrooms[split] = study.evaluation(
                f"headroom, {split} scenes", study.out / "evals" / "headroom" / f"{split}.json",
                key, lambda split=split, st=st: work(split, st))


ABLATION = Headroom()
