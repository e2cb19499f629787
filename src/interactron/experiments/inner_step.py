"""How much can one SGD step on the detector gain? The oracle ceiling of the inner step.

    python -m interactron.experiments inner_step [--config configs/cpu.yaml] [--detector DIR]
        [--tasks 16]

Takes a batch of training tasks and steps θ along the *true* frame-0 gradient
∇θ L_det(θ, f₀) (the best a learned loss could emulate) for several step sizes α, with θ
restricted to different parts of the decoder + heads, and prints the change of the frame-0
loss (each a row of the result). Also the change from the untrained supervisor's gradient (a
random learned loss).
Needs the preset's store; the detector is the shipped one unless ``--detector`` names another
(the feature cache is built if missing).
"""

from __future__ import annotations

import numpy as np
import torch

from interactron.config import load_config
from interactron.data.datasets import batch_indices
from interactron.experiments.ceilings import STEP_ALPHAS
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.results import Result, new_result, row, write_result
from interactron.methods.base import first_frame, frame
from interactron.train import batch_frames, prepare

SUBSETS = {
    "decoder + heads (paper)": lambda k: True,
    "decoder": lambda k: k.startswith("decoder."),
    "class head": lambda k: k.startswith("class_embed."),
    "box head": lambda k: k.startswith("bbox_embed."),
    "decoder + class head": lambda k: k.startswith(("decoder.", "class_embed.")),
}


def measure(config: str, detector: str, tasks: int) -> Result:
    """The frame-0 loss change after one step along the true and the untrained gradient, for
    each of :data:`SUBSETS` and :data:`STEP_ALPHAS`, over ``tasks`` training tasks (0: all)
    of ``config``'s store."""
    cfg = load_config(config, ["adapt.theta=decoder_and_heads", f"train.detector={detector}"])
    method, _, cache, _ = prepare(cfg, "interactron-rand", progress=True)
    batch = batch_indices(0, tasks or cache.num_tasks, cache.num_tasks, cfg.seed)
    frames = batch_frames(method, cache, batch, [0] * len(batch),
                          [np.random.default_rng([cfg.seed, k]) for k in batch])
    theta = {k: v.detach() for k, v in method.theta().items()}
    targets = [f[0] for f in frames.targets]

    def loss_at(step: dict[str, torch.Tensor]) -> float:
        params = {k: theta[k] - step[k] for k in theta}
        with torch.no_grad():
            out = frame(method.decode(params, first_frame(frames), per_task=True), 0)
        return method.detection_loss(out, targets).item()

    zero = {k: torch.zeros(len(batch), *v.shape) for k, v in theta.items()}
    base = loss_at(zero)
    true = method.detection_gradients(frames)
    untrained = method.inner_gradients(theta, frames, create_graph=False)
    result = new_result("inner_step", [cfg.store, detector], cfg.to_dict())
    print(f"{config}: {len(batch)} training tasks, frame-0 loss {base:.3f} before the step")
    print("change of the frame-0 loss after θ ← θ − α g, by α:")
    print(f"  {'θ':32s} {'gradient':10s} " + " ".join(f"{a:>8g}" for a in STEP_ALPHAS))
    for name, keep in SUBSETS.items():
        n = sum(v.numel() for k, v in theta.items() if keep(k))
        for label, g in (("true f0", true), ("random", untrained)):
            changes = [loss_at({k: (a * g[k] if keep(k) else zero[k]) for k in theta}) - base
                       for a in STEP_ALPHAS]
            result.rows.extend(row(f"{name}, {label} gradient, alpha {a:g}", "train",
                                   "frame-0 loss change", d) for a, d in zip(STEP_ALPHAS, changes,
                                                                              strict=True))
            print(f"  {name + f' ({n / 1e3:.0f} k)':32s} {label:10s} "
                  + " ".join(f"{d:+8.3f}" for d in changes))
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("inner_step", __doc__, "config", "detector", "tasks", "out", "threads",
                tasks=16)
    args = setup(ap.parse_args(argv))
    result = measure(args.config, args.detector, args.tasks)
    print(f"wrote {write_result(result, out_path(args, 'train'))}")


if __name__ == "__main__":
    main()
