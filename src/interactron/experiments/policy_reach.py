"""Policy reach: how many of the frozen detector's frame-0 misses does a trajectory reach?

    python -m interactron.experiments policy_reach [--store data/cpu_val] [--policy RUN ...]

A frame-0 object is *missed* when the frozen detector has no same-class detection with
IoU ≥ 0.5 and score ≥ 0.3 on it. A trajectory *reaches* a missed object when a later frame
of it shows the object at least 1.5× larger (visible pixels) than frame 0 does, or the
frozen detector detects it there (same rule). Printed per policy: the fraction of missed
objects reached, and of all frame-0 objects seen 1.5× larger; for a trained run's rollouts and
the lowest-IFGA picks also how many distinct action sequences they are and how often each
action is taken (a policy collapsed onto one action shows as 1 sequence). Policies: uniform
random (the exact mean over all 4ⁿ trajectories of each task), the best trajectory of each
task (the ceiling), fixed action sequences (each action repeated, and the one sequence that
reaches the most misses over these tasks: a policy blind to the frames does no better),
trained runs (``--policy``: their own rollouts) and, with ``--ifga RUN``, each task's
lowest-IFGA trajectory under RUN's learned loss (what P_exp would clone: chosen with frame
0's labels).

``--score RUN[@BASELINE] ...`` then scores each method (``@view-teacher``: that test-time
baseline around RUN) on frame 0 after three choices of each task's trajectory: its own
rollouts, the trajectory that reaches the most misses (ties: the most objects seen larger)
and the one that reaches the fewest: AP50 and its gain over the frozen detector, with the
paired-bootstrap 95 % interval over tasks. What a perfect exploration policy would buy it.
"""

from __future__ import annotations

import collections
import itertools
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from interactron.data.features import build_cache
from interactron.data.reach import reach, task_table, trajectory_counts
from interactron.data.store import Store
from interactron.data.tree import follow
from interactron.evaluation import trajectory_rng
from interactron.experiments.ceilings import reach_interval
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.gradients import every_trajectory
from interactron.experiments.results import (
    Result,
    Row,
    gain_rows,
    new_result,
    row,
    write_result,
)
from interactron.experiments.scoring import Scorer
from interactron.methods import load_method
from interactron.sim.base import ACTION_NAMES, Action
from interactron.stats import interval_text


def action_mix(sequences: list[tuple[int, ...]]) -> tuple[int, dict[str, int]]:
    """How many distinct action sequences, and how often each action is taken in all: a
    policy that has collapsed onto one action shows it here."""
    counts = collections.Counter(a for seq in sequences for a in seq)
    return len(set(sequences)), {ACTION_NAMES[Action(a)]: counts[a] for a in range(len(Action))}


def best_fixed_sequence(per_traj: list[np.ndarray]) -> int:
    """The index of the one trajectory that reaches the most misses summed over all tasks
    (``per_traj``: each task's (misses reached, objects seen larger) of every trajectory):
    chosen on these tasks, it is the best a policy blind to the frames could do."""
    return int(np.sum([p[0] for p in per_traj], axis=0).argmax())


def lowest_ifga(run: str, cache, every: list[tuple[int, ...]], chunk: int = 64) -> list[int]:
    """Each task's index (into ``every``, base-A order) of the trajectory of lowest IFGA under
    ``run``'s learned loss."""
    model = load_method(run)
    assert len(every) == model.n_actions ** cache.depth
    return [int(torch.cat([c for *_, c in every_trajectory(model, cache, task, chunk)]).argmin())
            for task in tqdm(range(cache.num_tasks), desc=f"IFGA of {Path(run).name}")]


def score_on_reach(runs: list[str], store: Store, cache, frozen, tables: list[dict],
                   every: list[tuple[int, ...]], per_traj: list[np.ndarray]) -> list[Row]:
    """``--score``: each run's AP50 gain over the frozen detector on its own rollouts, on each
    task's most-reaching and on its least-reaching trajectory (``per_traj``: each task's
    (misses reached, objects seen larger) of every trajectory, rows first)."""
    picks: dict[str, list[list[int]]] = {"most misses reached": [],
                                         "fewest misses reached": []}
    for t, counts in zip(tables, per_traj, strict=True):
        key = np.array([1000, 1]) @ counts  # misses reached, then objects seen larger
        for name, k in (("most misses reached", key.argmax()),
                        ("fewest misses reached", key.argmin())):
            picks[name].append(follow(t["transitions"], every[int(k)]))
    scorer = Scorer(store)
    base = scorer.matches(scorer.method(frozen, cache, 0)["results"])
    rows: list[Row] = []
    for spec in runs:
        run, _, baseline = spec.partition("@")
        m = load_method(run, baseline or None)
        for name, chosen in (("own rollouts", None), *picks.items()):
            if chosen is not None:
                m.rollout = lambda cache, task, rng, chosen=chosen: chosen[task]
            r = scorer.method(m, cache, m.cfg.seed)
            gain = scorer.gain(scorer.matches(r["results"]), base)["AP50"]
            rows.append(row(f"{spec}, {name}", store.root.name, "AP50", r["AP50"]))
            rows.extend(gain_rows(f"{spec}, {name}", store.root.name, {"AP50": gain}))
            print(f"  {spec:40s} {name:22s} AP50 {r['AP50']:.3f}  gain "
                  f"{interval_text(gain)}", flush=True)
    return rows


class ReachTable:
    """The reach rows of one store, printed as they come: ``per_traj`` holds each task's
    (misses reached, objects seen larger) of every trajectory, base-A order."""

    def __init__(self, result: Result, scenes: str, per_traj: list[np.ndarray],
                 n_missed: int, n_objects: int) -> None:
        self.result, self.scenes, self.per_traj = result, scenes, per_traj
        self.n_missed, self.n_objects = n_missed, n_objects

    def line(self, name: str, missed_reached: float, seen_larger: float) -> None:
        """A policy's fraction of the misses reached and of the objects seen larger."""
        self.result.rows.append(row(name, self.scenes, "misses reached", missed_reached))
        self.result.rows.append(row(name, self.scenes, "objects seen 1.5x larger",
                                    seen_larger))
        print(f"  {name:34s} misses reached {100 * missed_reached:5.1f} %   objects seen "
              f"1.5x larger {100 * seen_larger:5.1f} %", flush=True)

    def picked(self, name: str, ks: list[int]) -> None:
        """:meth:`line` of each task's trajectory ``ks[task]`` (an index into every one)."""
        pairs = list(zip(self.per_traj, ks, strict=True))
        self.line(name, sum(p[0][k] for p, k in pairs) / self.n_missed,
                  sum(p[1][k] for p, k in pairs) / self.n_objects)

    def mix(self, name: str, sequences: list[tuple[int, ...]]) -> None:
        """The rows of :func:`action_mix` of a policy's action sequences."""
        distinct, counts = action_mix(sequences)
        self.result.rows.append(row(name, self.scenes, "distinct action sequences", distinct))
        for action, n in counts.items():
            self.result.rows.append(row(name, self.scenes, f"{action} taken", n))
        print(f"  {'':34s} distinct action sequences {distinct}; actions taken: "
              + ", ".join(f"{a} {n}" for a, n in counts.items()), flush=True)


def rollout_reach(run: str, cache, tables: list[dict], table: ReachTable,
                  random_mean: np.ndarray) -> None:
    """``--policy``: the reach of ``run``'s own rollouts, its action mix and its gain over a
    random policy (``random_mean``: each task's misses reached on average) with a bootstrap
    interval over tasks."""
    m = load_method(run)
    got_m, got_l, sequences = np.zeros(len(tables)), 0, []
    for task, t in enumerate(tables):
        taken: list[int] = []
        with torch.no_grad():
            states = m.rollout(cache, task, trajectory_rng(m.cfg.seed, task), taken)
        r_m, r_l = reach(t, states)
        got_m[task] = r_m[t["missed"]].sum()
        got_l += int(r_l.sum())
        sequences.append(tuple(taken))
    table.line(f"{run}", got_m.sum() / table.n_missed, got_l / table.n_objects)
    table.mix(f"{run}", sequences)
    missed = np.array([t["missed"].sum() for t in tables], dtype=float)
    lo, hi = reach_interval(got_m - random_mean, missed)
    over = (got_m - random_mean).sum() / table.n_missed
    table.result.rows.append(row(f"{run}", table.scenes, "misses reached over random", over,
                                 (lo, hi)))
    print(f"  {'':34s} over random {100 * over:+.1f} points [{100 * lo:+.1f}, "
          f"{100 * hi:+.1f}] (95 %, bootstrap over tasks)")


def measure(store_path: str, detector: str, policies: list[str], ifga: list[str],
            score: list[str]) -> Result:
    """Every reach row of the module docstring on ``store_path``'s test split, with the
    misses of ``detector``: the fixed policies', each of ``policies``' rollouts, each of
    ``ifga``'s lowest-IFGA picks, then ``score``'s AP50 on the chosen trajectories."""
    store = Store(store_path)
    model = load_method(detector)
    frozen = model.detector.eval()
    cache = build_cache(frozen, detector, store, "test", progress=True)
    depth = cache.depth
    tables = [task_table(store, "test", cache, frozen, t) for t in range(cache.num_tasks)]
    n_missed = sum(int(t["missed"].sum()) for t in tables)
    n_objects = sum(len(t["missed"]) for t in tables)
    print(f"{store.root}: {cache.num_tasks} tasks, {n_objects} frame-0 objects, "
          f"{n_missed} missed by the frozen detector ({100 * n_missed / n_objects:.0f} %)")
    every = list(itertools.product(range(len(Action)), repeat=depth))
    per_traj = [trajectory_counts(t, depth).T for t in tables]  # (missed reached, seen larger)
    result = new_result("policy_reach", [store_path, detector], objects=n_objects,
                        missed=n_missed)
    table = ReachTable(result, store.root.name, per_traj, n_missed, n_objects)
    table.line("uniform random (exact mean)", sum(p[0].mean() for p in per_traj) / n_missed,
               sum(p[1].mean() for p in per_traj) / n_objects)
    table.line("best trajectory of each task", sum(p[0].max() for p in per_traj) / n_missed,
               sum(p[1].max() for p in per_traj) / n_objects)
    for a in range(len(Action)):
        table.picked(f"always {ACTION_NAMES[Action(a)]}",
                     [every.index((a,) * depth)] * len(per_traj))
    k = best_fixed_sequence(per_traj)
    table.picked("best fixed sequence: " + ", ".join(ACTION_NAMES[Action(a)] for a in every[k]),
                 [k] * len(per_traj))
    random_mean = np.array([p[0].mean() for p in per_traj])
    for run in policies:
        rollout_reach(run, cache, tables, table, random_mean)
    for run in ifga:
        ks = lowest_ifga(run, cache, every)
        table.picked(f"lowest IFGA, {run}", ks)
        table.mix(f"lowest IFGA, {run}", [every[k] for k in ks])
    if score:
        result.rows.extend(score_on_reach(score, store, cache, model, tables, every, per_traj))
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("policy_reach", __doc__, "store", "detector", "out", "threads")
    ap.add_argument("--policy", nargs="*", default=[], help="trained runs to roll out")
    ap.add_argument("--ifga", nargs="*", default=[],
                    help="Interactron runs: also the reach of each task's lowest-IFGA trajectory")
    ap.add_argument("--score", nargs="*", default=[], metavar="RUN[@BASELINE]",
                    help="methods to score on each task's most / least reaching trajectory")
    args = setup(ap.parse_args(argv))
    result = measure(args.store, args.detector, args.policy, args.ifga, args.score)
    print(f"wrote {write_result(result, out_path(args, args.store))}")


if __name__ == "__main__":
    main()
