"""Can the learned policy clone an exact expert at all? The policy loss alone, many epochs.

    python -m interactron.experiments policy_imitation --run runs/warm/interactron-reach-prior
        [--epochs 20]

Starts from a trained Interactron run whose cost table is full (``options.trajectory_cost:
reach``: every trajectory's reach of the detector's misses, known from the trees' labels) and
trains only the policy loss (L_pol of Algorithm 1, line 16: P_exp from that table, along a
uniformly random trajectory of each task each epoch) on the run's training tasks, with θ and
the learned loss left alone. ``--part policy`` trains the policy tokens and head only,
``--part supervisor`` the whole supervisor. After each of ``--at`` epochs, prints the
fraction of the frozen detector's frame-0 misses the policy's own rollouts reach on the
validation scenes (the ``policy_reach`` experiment's measure), beside a random policy's (exact
mean) and always-MoveAhead's. Weights are not saved: this measures learnability only.
"""

from __future__ import annotations

import time

import numpy as np
import torch
from tqdm import tqdm

from interactron.data.features import FeatureCache, build_cache
from interactron.data.reach import reach, task_table, trajectory_counts
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.experiments.flags import FlagError, out_path, parser, setup
from interactron.experiments.results import Result, new_result, row, write_result
from interactron.methods import load_method
from interactron.methods.base import Method
from interactron.sim.base import Action


def policy_reach_now(method: Method, cache: FeatureCache, tables: list[dict]
                     ) -> tuple[int, np.ndarray]:
    """How many of the frozen detector's misses (``tables``: each task's of
    :func:`~interactron.data.reach.task_table`) the policy's own rollouts reach, and how
    often each action is its first."""
    method.eval()
    got, firsts = 0, np.zeros(len(Action), dtype=int)
    with torch.no_grad():
        for task, t in enumerate(tables):
            states = method.rollout(cache, task, trajectory_rng(0, task))
            got += int(reach(t, states)[0][t["missed"]].sum())
            firsts[method.next_action(cache.gather([task], [[0]]), trajectory_rng(0, task))] += 1
    method.train()
    return got, firsts


def policy_epoch(method: Method, opt: torch.optim.Optimizer, cache: FeatureCache,
                 rng: np.random.Generator, batch: int, epoch: int) -> dict[str, float]:
    """One epoch of the policy loss alone over ``cache``'s tasks in ``rng``'s order, each along
    a uniformly random trajectory; the last batch's logs."""
    n, depth = cache.num_tasks, cache.depth
    order = rng.permutation(n)
    for b in tqdm(range(0, n, batch), desc=f"epoch {epoch}", leave=False, disable=None):
        tasks = [int(k) for k in order[b:b + batch]]
        actions = [[int(a) for a in rng.integers(0, len(Action), depth)] for _ in tasks]
        frames = cache.gather(tasks, [follow(cache.tree(k), a)
                                      for k, a in zip(tasks, actions, strict=True)])
        frames.tasks, frames.actions = tasks, actions
        opt.zero_grad(set_to_none=True)
        loss, logs = method.policy_loss(frames)
        loss.backward()
        opt.step()
    return logs


def measure(run: str, detector: str, train_store: str, val_store: str, part: str, lr: float,
            epochs: int, at: set[int], batch: int) -> Result:
    """Train ``run``'s policy loss alone (``part``: the policy tokens and head, or the whole
    supervisor) for ``epochs`` on ``train_store``; the misses of ``detector`` on ``val_store``
    its rollouts reach before and after each epoch of ``at``, beside a random policy's."""
    torch.manual_seed(0)
    method = load_method(run)
    if not getattr(method, "learned_policy", False) or method.cost_table.isnan().any():
        raise FlagError(f"{run}: needs an Interactron run with a full cost table "
                        "(options.trajectory_cost=reach)")
    train_cache = build_cache(method.detector, detector, Store(train_store), "train",
                              method.cfg.train.feature_dtype)
    val = Store(val_store)
    val_cache = build_cache(method.detector, detector, val, "test",
                            method.cfg.train.feature_dtype)
    frozen = load_method(detector).detector.eval()  # whose misses are counted
    tables = [task_table(val, "test", val_cache, frozen, t) for t in range(val_cache.num_tasks)]
    missed = sum(int(t["missed"].sum()) for t in tables)
    counts = [trajectory_counts(t, val_cache.depth) for t in tables]
    ahead = method.trajectory_index([0] * val_cache.depth)  # always MoveAhead
    result = new_result("policy_imitation", [train_store, val_store, detector, run],
                        method.cfg.to_dict())
    scenes = val.root.name
    result.rows.append(row("random policy (exact mean)", scenes, "misses reached",
                           sum(c[:, 0].mean() for c in counts) / missed))
    print(f"validation: random {100 * sum(c[:, 0].mean() for c in counts) / missed:.1f} %, "
          f"always MoveAhead {100 * sum(c[ahead, 0] for c in counts) / missed:.1f} %, best "
          f"{100 * sum(c[:, 0].max() for c in counts) / missed:.1f} % of {missed} misses")

    def score(epoch: int) -> None:
        got, firsts = policy_reach_now(method, val_cache, tables)
        result.rows.append(row(f"the policy after epoch {epoch}", scenes, "misses reached",
                               got / missed, first_actions=firsts.tolist()))
        print(f"  after epoch {epoch}: the policy reaches {100 * got / missed:.1f} %; first "
              f"actions (ahead, back, left, right) {firsts.tolist()}", flush=True)

    names = ("policy_tokens", "policy_head") if part == "policy" else ("",)
    params = [p for n, p in method.supervisor.named_parameters() if n.startswith(names)]
    for p in method.parameters():
        p.requires_grad_(False)
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.Adam(params, lr=lr)
    rng = np.random.default_rng(0)
    method.train()
    score(0)
    start = time.process_time()
    for epoch in range(1, epochs + 1):
        logs = policy_epoch(method, opt, train_cache, rng, batch, epoch)
        print(f"epoch {epoch}: last batch's policy loss {logs['policy_loss']:.3f}, agreement "
              f"{logs['policy_agreement']:.2f}; {time.process_time() - start:.0f} CPU-s",
              flush=True)
        if epoch in at:
            score(epoch)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("policy_imitation", __doc__, "detector", "out", "threads")
    ap.add_argument("--run", required=True, help="a trained Interactron run")
    ap.add_argument("--train-store", default="data/cpu")
    ap.add_argument("--val-store", default="data/cpu_val")
    ap.add_argument("--part", choices=("policy", "supervisor"), default="supervisor")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--epochs", type=int, default=20)
    ap.add_argument("--at", default="1,2,5,10,20", help="epochs after which to measure reach")
    ap.add_argument("--batch", type=int, default=16)
    args = setup(ap.parse_args(argv))
    try:
        result = measure(args.run, args.detector, args.train_store, args.val_store, args.part,
                         args.lr, args.epochs, {int(a) for a in args.at.split(",")}, args.batch)
    except FlagError as e:
        ap.error(str(e))
    print(f"wrote {write_result(result, out_path(args, args.val_store))}")


if __name__ == "__main__":
    main()
