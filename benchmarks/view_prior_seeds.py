"""3-seed gains of Interactron-Rand with adapt.view_prior=0.1 over the frozen detector, the view
teacher (same seeds, so the same trajectories) and the paper-form Interactron-Rand, paired
bootstrap over tasks, on the validation, held-out and test scenes. The runs first:

    P="interactron-rand adapt.view_prior=0.1"
    benchmarks/lever.sh runs/prior/interactron-rand-0.1 $P
    benchmarks/lever.sh runs/prior/interactron-rand-0.1-seed1 $P seed=1
    benchmarks/lever.sh runs/prior/interactron-rand-0.1-seed2 $P seed=2

and the paper-form seeds of `reproduce --preset cpu --seeds 3 --data data --out runs/study`.
"""
import json

from interactron.data.store import Store
from interactron.metrics import evaluate_checkpoint
from interactron.stats import Matches, interval_text, paired_bootstrap

RUNS = ["runs/prior/interactron-rand-0.1", "runs/prior/interactron-rand-0.1-seed1",
        "runs/prior/interactron-rand-0.1-seed2"]
DET = "checkpoints/cpu/detector"
for split, store, other in (("val", "data/cpu_val", True), ("holdout", "data/cpu_holdout", True),
                            ("test", "data/cpu", False)):
    st = Store(store)
    gt = json.loads(st.coco_path("test_frame0").read_text())
    ours = [evaluate_checkpoint(r, st, s, other_scenes=other, with_results=True)
            for s, r in enumerate(RUNS)]
    det = evaluate_checkpoint(DET, st, 0, other_scenes=other, with_results=True)
    vt = [evaluate_checkpoint(DET, st, s, "view-teacher", other_scenes=other, with_results=True)
          for s in range(3)]
    paper = [evaluate_checkpoint(f"runs/study/interactron-rand/seed{s}", st, s, other_scenes=other,
                                 with_results=True) for s in range(3)]

    def m(rs: list[dict], gt: dict = gt) -> list[Matches]:
        return [Matches(gt, r["results"]) for r in rs]

    ap50 = [r["AP50"] for r in ours]
    mean = sum(ap50) / 3
    std = (sum((a - mean) ** 2 for a in ap50) / 3) ** 0.5
    g_det = paired_bootstrap(m(ours), m([det]))
    g_vt = paired_bootstrap(m(ours), m(vt))
    g_paper = paired_bootstrap(m(ours), m(paper))
    print(f"{split}: AP50 {', '.join(f'{a:.3f}' for a in ap50)} = {mean:.3f} ± {std:.3f}; "
          f"over detector AP50 {interval_text(g_det['AP50'])} AP {interval_text(g_det['AP'])} "
          f"AP75 {interval_text(g_det['AP75'])}; over view teacher (3 seeds) AP50 "
          f"{interval_text(g_vt['AP50'])} AP {interval_text(g_vt['AP'])}; over the paper-form "
          f"Interactron-Rand (3 seeds) AP50 {interval_text(g_paper['AP50'])}")
