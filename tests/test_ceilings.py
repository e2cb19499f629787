"""interactron.experiments.ceilings: the oracle step descends each task's own frame-0 loss,
fine-tuning lowers the training tasks' loss, and policy reach counts what a trajectory
reaches (the best one at least random's mean, a policy that follows it exactly the best),
the premise (P) steps on the later frames' labels alone;
the scorer scores several θ in one pass as it scores each alone."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from interactron.data.features import build_cache
from interactron.data.reach import trajectory_counts
from interactron.data.store import Store
from interactron.experiments import ceilings as hr
from interactron.experiments.scoring import Scorer
from interactron.methods import load_method
from interactron.methods.base import first_frame, frame, task_slice


def frozen_and_cache(store: Path, detector: Path, split: str = "test",
                     theta: str = "decoder_and_class_head"):
    det = load_method(detector, values={"adapt": {"theta": theta}})
    return det, build_cache(det.detector, detector, Store(store), split, "float32")


def frame0_losses(det, cache, theta_of) -> list[float]:
    """Each task's frame-0 detection loss under the θ that ``theta_of`` gives."""
    tasks = list(range(cache.num_tasks))
    frames = cache.gather(tasks, [[0]] * len(tasks))
    params, per_task = theta_of(frames)
    with torch.no_grad():
        out = frame(det.decode(params, first_frame(frames), per_task=per_task), 0)
        return [det.detection_loss(task_slice(out, i), [frames.targets[i][0]]).item()
                for i in tasks]


def test_the_oracle_step_descends_every_tasks_own_frame0_loss(smoke_store: Path,
                                                              smoke_detector: Path) -> None:
    det, cache = frozen_and_cache(smoke_store, smoke_detector)
    theta = {k: v.detach() for k, v in det.theta().items()}
    before = frame0_losses(det, cache, lambda f: (theta, False))
    same = frame0_losses(det, cache, hr.oracle_theta(det, 0.0))
    assert np.allclose(same, before, rtol=1e-5)  # α 0: θ itself, per task
    after = frame0_losses(det, cache, hr.oracle_theta(det, 1e-4))
    assert all(a < b for a, b in zip(after, before, strict=True)), (before, after)
    # the step is each task's own: task 0's gradient applied to task 1 is another θ
    frames = cache.gather([0, 1], [[0], [0]])
    p = {k: v.expand(2, *v.shape) for k, v in theta.items()}
    g = hr.true_gradients(det, p, frames)
    assert any(not torch.allclose(v[0], v[1]) for v in g.values())


def test_the_scorer_scores_each_theta_of_one_pass_as_alone(smoke_store: Path,
                                                           smoke_detector: Path) -> None:
    det, cache = frozen_and_cache(smoke_store, smoke_detector)
    scorer = Scorer(Store(smoke_store))
    theta = {k: v.detach() for k, v in det.theta().items()}
    oracle = hr.oracle_theta(det, 1e-2)
    both = {name: m["results"] for name, m in scorer.thetas(
        det, cache, lambda f: {"frozen": (theta, False), "oracle": oracle(f)}, batch=2).items()}
    alone = [scorer.theta(det, cache, t, batch=2) for t in ((lambda f: (theta, False)), oracle)]
    assert all({"AP", "AP50", "AP75", "per_class"} <= set(m) for m in alone)
    alone = [m["results"] for m in alone]
    for name, ref in zip(("frozen", "oracle"), alone, strict=True):
        got = both[name]
        assert [r["image_id"] for r in got] == [r["image_id"] for r in ref]
        assert np.allclose([r["score"] for r in got], [r["score"] for r in ref], atol=1e-6)
    assert not np.allclose([r["score"] for r in both["frozen"]],  # the two θ differ
                           [r["score"] for r in both["oracle"]], atol=1e-6)


def test_fine_tuning_lowers_the_training_tasks_frame0_loss(smoke_store: Path,
                                                           smoke_detector: Path) -> None:
    det, train_cache = frozen_and_cache(smoke_store, smoke_detector, "train",
                                        "decoder_and_heads")  # the box terms can fall too
    theta = {k: v.detach() for k, v in det.theta().items()}
    before = np.mean(frame0_losses(det, train_cache, lambda f: (theta, False)))
    tuned = hr.finetune_theta(det, train_cache, epochs=100, lr=3e-3, batch=3, clip=1.0, seed=0)
    after = np.mean(frame0_losses(det, train_cache, lambda f: (tuned, False)))
    assert after < 0.5 * before, (before, after)
    again = hr.finetune_theta(det, train_cache, epochs=100, lr=3e-3, batch=3, clip=1.0, seed=0)
    assert all(torch.equal(again[k], tuned[k]) for k in tuned)  # the seed decides it all


def test_policy_reach_counts_what_each_trajectory_reaches(smoke_store: Path,
                                                          smoke_detector: Path) -> None:
    det, cache = frozen_and_cache(smoke_store, smoke_detector)
    store = Store(smoke_store)
    tables = hr.reach_tables(store, cache, det.detector)
    for t in tables:  # a mock detector that misses every object: each is a miss to reach
        t["missed"] = np.ones_like(t["missed"])
    best = hr.most_reaching(tables, cache.depth)
    stay = [[0] * (cache.depth + 1) for _ in tables]  # frame 0 again: nothing new is reached
    r = hr.policy_reach(tables, cache.depth, {"best": best, "stay": stay})
    rows = {p["policy"].split(" ")[0]: p for p in r["rows"]}
    counts = [trajectory_counts(t, cache.depth) for t in tables]
    n = sum(len(t["missed"]) for t in tables)
    assert r["missed"] == r["objects"] == n
    assert np.isclose(rows["random"]["missed_reached"], sum(c[:, 0].mean() for c in counts) / n)
    assert rows["the"]["missed_reached"] == rows["best"]["missed_reached"] == \
        sum(c[:, 0].max() for c in counts) / n
    assert rows["the"]["missed_reached"] >= rows["random"]["missed_reached"]
    assert rows["stay"]["missed_reached"] == 0.0
    over = rows["stay"]["over_random"]
    assert over["hi"] <= 0 and np.isclose(over["gain"], -rows["random"]["missed_reached"])
    assert rows["best"]["over_random"]["lo"] >= 0


def test_the_premise_steps_on_the_later_frames_labels_and_never_reads_frame_0s(
        smoke_store: Path, smoke_detector: Path, monkeypatch) -> None:
    """(P): θ moves along the summed true loss of a random walk's later frames, each task's
    own; no state 0 (frame 0, or a walk back to it) is ever gathered, so changing frame 0's
    labels changes nothing."""
    det, cache = frozen_and_cache(smoke_store, smoke_detector)
    tasks = list(range(cache.num_tasks))
    frames = cache.gather(tasks, [[0]] * len(tasks))
    frames.tasks = tasks
    asked: list[list[int]] = []
    gather = cache.gather
    monkeypatch.setattr(cache, "gather", lambda t, s: asked.extend(s) or gather(t, s))
    params, per_task = hr.premise_theta(det, cache, 1e-3, 2, seed=0)(frames)
    assert per_task and asked and all(0 not in states for states in asked)
    theta = {k: v.detach() for k, v in det.theta().items()}
    walks = [[s for s in hr.random_walk(cache.tree(t), cache.depth,
                                        hr.trajectory_rng(0, t)) if s != 0] for t in tasks]
    moved = [i for i, w in enumerate(walks) if w]
    assert moved, "the smoke store's walks leave frame 0"
    i = moved[0]
    later = gather([i], [walks[i]])
    want = theta
    for _ in range(2):  # two steps by hand: the sum of the later frames' own losses
        p = {k: v.clone().requires_grad_() for k, v in want.items()}
        out = det.decode(p, later, per_task=False)
        loss = sum(det.detection_loss(frame(out, f), [t]) for f, t in
                   enumerate(later.targets[0]))
        g = torch.autograd.grad(loss, list(p.values()), allow_unused=True)
        want = {k: v - 1e-3 * (0 if gk is None else gk)
                for (k, v), gk in zip(want.items(), g, strict=True)}
    for k in theta:
        torch.testing.assert_close(params[k][i], want[k].detach(), rtol=1e-5, atol=1e-7)
    assert any(not torch.equal(params[k][i], theta[k]) for k in theta), "θ must move"
    for t in frames.targets:  # frame 0's labels replaced by nonsense: the same θ
        t[0] = {"labels": torch.zeros(0, dtype=torch.long), "boxes": torch.zeros(0, 4)}
    again, _ = hr.premise_theta(det, cache, 1e-3, 2, seed=0)(frames)
    assert all(torch.equal(again[k], params[k]) for k in params)
