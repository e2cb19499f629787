"""The experiments: measurements of the effect beside the paper's method, each a command.

    python -m interactron.experiments NAME [--help | ARGS ...]
    python -m interactron.experiments.NAME [ARGS ...]

They share their flags (:mod:`.flags`), write one form of result (:mod:`.results`, under
runs/experiments/NAME/; ``--findings``: the findings' copy under docs/results/NAME/),
score frame 0 through the project's evaluator (:mod:`.scoring`) and
keep the code only they call beside them: the ceilings (:mod:`.ceilings`, also scored by
``interactron reproduce --ablations headroom``), the gradients of frame 0 they compare
(:mod:`.gradients`), the multi-view marks (:mod:`.views`), the sets of scenes and the
command line that drives whole runs (:mod:`.scenes`) and the levers table of the findings
page (:mod:`.levers`, docs/findings.md).
"""

EXPERIMENTS = {
    "headroom": "the oracle step, fine-tuning on task data and a perfect policy, swept",
    "inner_step": "what one SGD step along the true frame-0 gradient gains, by α and θ part",
    "gradient_alignment": "where a learned loss's step points against frame 0's true gradient",
    "policy_reach": "how many of the frozen detector's misses each policy reaches",
    "policy_imitation": "whether the learned policy can clone an exact expert at all",
    "trajectory_costs": "IFGA against the adapted frame-0 loss as a trajectory's cost",
    "test_time_step": "the step size of TENT and pseudo-labels, on training tasks",
    "seed_gains": "several seeds of a method against the detector and other methods",
    "view_ceiling": "what the other views can tell about frame 0, mapped perfectly",
    "view_ceiling_figure": "the figure of view_ceiling's results on the three sets of scenes",
    "detector_ablation": "what each DETR convergence remedy buys at a short equal budget",
    "lever": "train one method with some options and score it on the three sets of scenes",
    "unseen_scenes": "the shipped checkpoints on scenes nobody trained on",
    "more_scenes": "the runs on 200 and 300 training scenes, from nothing to their scores",
    "levers": "the levers table of docs/findings.md, made from its result",
    "gate": "a world's ceilings that need no method, against the targets it must meet",
    "worlds": "the worlds table of docs/findings.md: every world tried, with its gate",
    "misses": "what the frozen detector's frame-0 misses are, and how many the views mend",
}
