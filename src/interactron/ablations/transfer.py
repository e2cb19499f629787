"""Paper Table 2: the study's detector and trained runs evaluated in the other appearance
domain, next to a detector pretrained with that domain's frames included."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from interactron.integrity import sha256
from interactron.reproduce import Main, Study, run_key, store_key, variant


class Transfer:
    """Every main run, on the alt domain's test tasks, their detections kept for the gains'
    intervals (the study's ``transfer_scenes``)."""

    name, table, seeded = "transfer", "transfer", False

    def run(self, study: Study, main: Main, seeds: list[int]) -> None:
        """Collect and cache the alt domain, pretrain its reference detector, evaluate."""
        cfg, out = study.cfg, study.out
        alt = variant(cfg, store=f"{cfg.store}-alt", sim={"domain": "alt"},
                      collect={"n_train_tasks": 0})
        store = study.collect(alt, "collect alt domain")
        study.features(store, "feature caches, alt domain", splits=("test",))
        det_dir = Path(cfg.train.detector)
        seed0 = seeds[0]
        study.transfer_store = store

        def scored(row: str, gains_row: str, metrics: dict[str, Any]) -> None:
            """A row of Table 2, its detections kept for the gains' intervals over tasks."""
            study.add(self.table, row, {k: v for k, v in metrics.items() if k != "results"})
            study.transfer_scenes.setdefault("alt", {}).setdefault(gains_row, []).append(
                metrics)

        scored("single-frame (default domain)", "single-frame", study.evaluation(
            "evaluate single-frame, alt domain", out / "evals" / "transfer" / "single-frame.json",
            study.eval_key("transfer", main.digest, store_key(alt), "with results"),
            lambda: study.evaluate(det_dir, store, seed0, with_results=True)))
        ref_dir = out / "ablations" / "transfer" / "detector-alt"
        ref = variant(alt, pretrain={"iterations": max(1, cfg.pretrain.iterations // 4),
                                     "warmup": max(1, cfg.pretrain.warmup // 4)})
        study.detector(ref, ref_dir, "pretrain detector with the alt domain", init=det_dir,
                       extra=cfg.store)
        row = "single-frame (alt domain included)"
        scored(row, row, study.evaluation(
            "evaluate single-frame (alt included), alt domain",
            out / "evals" / "transfer" / "single-frame-alt.json",
            study.eval_key("transfer-ref", sha256(ref_dir / "model.safetensors"),
                           store_key(alt), "with results"),
            lambda: study.evaluate(ref_dir, store, seed0, with_results=True)))
        for (method, seed), run in main.runs.items():
            scored(method, method, study.evaluation(
                f"evaluate {method} seed{seed}, alt domain",
                out / "evals" / "transfer" / method / f"seed{seed}.json",
                study.eval_key("transfer", run_key(run, method), store_key(alt), seed,
                               "with results"),
                lambda run=run, seed=seed: study.evaluate(run, store, seed, with_results=True)))


ABLATION = Transfer()
