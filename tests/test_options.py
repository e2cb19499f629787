"""The named departures from the paper an Interactron can take (interactron.options), and the
training-data options of the study: each does what it says."""

import json

import numpy as np
import pytest
import torch

from interactron.reproduce import identity

from . import reference
from .conftest import ROOT, smoke_config
from .test_methods import tiny_method

torch.set_num_threads(1)


def test_train_scenes_draws_every_batch_from_the_first_scenes_tasks(
        smoke_store, smoke_detector, tmp_path, monkeypatch) -> None:
    """train.scenes = K: the run trains on the tasks of scenes < K only, its epochs counted
    over those; 0 (the paper's) is every task, in the order it always had."""
    from interactron import train as training
    from interactron.data.store import Store

    from .conftest import train_overrides

    store = Store(smoke_store)
    scenes = [int(store.task("train", i).attrs["scene"]) for i in range(3)]
    k = min(scenes) + 1
    mine = [i for i, s in enumerate(scenes) if s < k]
    assert training.training_pool(store, 0) == [0, 1, 2]
    assert training.training_pool(store, k) == mine and len(mine) < 3
    drawn: list[int] = []
    real = training.batch_frames
    monkeypatch.setattr(training, "batch_frames", lambda m, c, tasks, *a: (
        drawn.extend(tasks), real(m, c, tasks, *a))[1])
    cfg = smoke_config(*train_overrides(smoke_store, smoke_detector, tmp_path),
                       f"train.scenes={k}", "train.eval_every=0")
    training.train(cfg, "multi-frame", tmp_path / "run", progress=False)
    assert set(drawn) == set(mine)
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["tasks_trained_on"] == len(mine) and meta["train_tasks"] == 3
    assert meta["total_steps"] == -(-cfg.train.epochs * len(mine) // cfg.train.batch_size)
    assert identity(smoke_config("train.scenes=0")) == identity(smoke_config())


def test_train_tasks_draws_every_batch_from_the_first_tasks(
        smoke_store, smoke_detector, tmp_path, monkeypatch) -> None:
    """train.tasks = K: the run trains on the store's first K tasks only; more than the store
    holds is one line naming the fix; fewer_tasks keeps the preset's number of steps."""
    from interactron import train as training
    from interactron.data.store import Store, StoreError
    from interactron.reproduce import fewer_tasks, variant

    from .conftest import train_overrides

    store = Store(smoke_store)
    assert training.training_pool(store, 0, 2) == [0, 1]
    with pytest.raises(StoreError, match=r"lower train\.tasks"):
        training.training_pool(store, 0, 4)
    drawn: list[int] = []
    real = training.batch_frames
    monkeypatch.setattr(training, "batch_frames", lambda m, c, tasks, *a: (
        drawn.extend(tasks), real(m, c, tasks, *a))[1])
    cfg = smoke_config(*train_overrides(smoke_store, smoke_detector, tmp_path))
    few = variant(cfg, train=fewer_tasks(cfg, 2))
    assert few.train.tasks == 2 and few.train.epochs > cfg.train.epochs
    training.train(variant(few, train={"eval_every": 0}), "multi-frame", tmp_path / "run",
                   progress=False)
    assert set(drawn) == {0, 1}
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["tasks_trained_on"] == 2 and meta["train_tasks"] == 3
    b = cfg.train.batch_size
    assert meta["total_steps"] == -(-few.train.epochs * 2 // b)
    big = smoke_config("collect.n_train_tasks=1000", "train.epochs=6", "train.batch_size=16")
    steps = lambda c, n: -(-c.train.epochs * n // c.train.batch_size)  # noqa: E731
    assert steps(variant(big, train=fewer_tasks(big, 200)), 200) == steps(big, 1000) == 375
    assert identity(smoke_config("train.tasks=0")) == identity(smoke_config())


def test_extra_stores_append_their_training_tasks_to_the_stores(
        smoke_store, smoke_detector, tmp_path, monkeypatch) -> None:
    """train.extra_stores: a store of another world's training tasks follows the store's own;
    its cache reads each task's frames from the right part, in the order asked; a run draws
    from every task of both; a store named twice and a scene filter beside it are refused."""
    from interactron import train as training
    from interactron.checkpoint import load_detector
    from interactron.config import ConfigError
    from interactron.data.collect import collect
    from interactron.data.features import ConcatCache, build_cache
    from interactron.data.store import Store, StoreError

    from .conftest import train_overrides

    more = tmp_path / "more"
    collect(smoke_config("sim.world_seed=1", "collect.n_pretrain_frames=0",
                         "collect.n_train_tasks=2", "collect.n_test_tasks=0"), more, workers=0,
            progress=False)
    detector = load_detector(smoke_detector)[0]
    parts = [build_cache(detector, smoke_detector, Store(s), "train", "float16", progress=False)
             for s in (smoke_store, more)]
    both = ConcatCache(parts)
    assert both.num_tasks == 5 and both.depth == parts[0].depth
    tasks, states = [3, 0, 4, 2, 1], [[0, 1], [0, 2], [0, 3], [0, 1], [0, 4]]
    got = both.gather(tasks, states)
    for i, (task, st) in enumerate(zip(tasks, states, strict=True)):
        part, local = (parts[0], task) if task < 3 else (parts[1], task - 3)
        want = part.gather([local], [st])
        assert torch.equal(got.memory[i], want.memory[0]) and torch.equal(got.ref[i], want.ref[0])
        assert all(torch.equal(a["boxes"], b["boxes"]) and torch.equal(a["labels"], b["labels"])
                   for a, b in zip(got.targets[i], want.targets[0], strict=True))
        assert np.array_equal(both.tree(task), part.tree(local))
    assert not torch.equal(got.memory[0], parts[0].gather([0], [[0, 1]]).memory[0])

    drawn: list[int] = []
    real = training.batch_frames
    monkeypatch.setattr(training, "batch_frames", lambda m, c, tasks, *a: (
        drawn.extend(tasks), real(m, c, tasks, *a))[1])
    sets = (*train_overrides(smoke_store, smoke_detector, tmp_path), "train.eval_every=0")
    training.train(smoke_config(*sets, f"train.extra_stores=[{more}]"), "multi-frame",
                   tmp_path / "run", progress=False)
    assert set(drawn) == {0, 1, 2, 3, 4}
    meta = json.loads((tmp_path / "run" / "meta.json").read_text())
    assert meta["tasks_trained_on"] == meta["train_tasks"] == 5
    with pytest.raises(StoreError, match="twice"):
        training.training_stores(smoke_config(*sets, f"train.extra_stores=[{more}, {more}]"),
                                 Store(smoke_store))
    with pytest.raises(ConfigError, match=r"train\.extra_stores"):
        smoke_config(*sets, f"train.extra_stores=[{more}]", "train.scenes=1")
    assert identity(smoke_config("train.extra_stores=[]")) == identity(smoke_config())


def test_view_prior_adds_the_view_teachers_gradient_to_the_inner_step() -> None:
    """options.view_prior = w: ∇θ of the inner loss is the learned loss's plus w × the view
    teacher's, for every task; φ still gets its meta-gradient; and the identity keeps the
    view teacher's knobs only where training reads them."""
    from interactron.models.view_loss import view_loss

    knobs = ("view_teacher.threshold=0.0", "view_teacher.floor=0.0")  # every query a label
    plain, frames = tiny_method("interactron-rand", *knobs)
    prior, _ = tiny_method("interactron-rand", *knobs, "options.view_prior=0.5")
    theta = {k: v.detach() for k, v in plain.theta().items()}
    g0 = plain.inner_gradients(theta, frames, create_graph=False)
    g1 = prior.inner_gradients(theta, frames, create_graph=False)
    for i in range(frames.memory.shape[0]):
        th = {k: v.clone().requires_grad_() for k, v in theta.items()}
        logits = plain.decode_task(th, frames.memory[i], frames.ref[i])["logits"]
        v = plain.cfg.view_teacher
        gv = torch.autograd.grad(view_loss(logits, v.threshold, v.floor, v.background),
                                 list(th.values()), allow_unused=True)
        for (k, v), g in zip(th.items(), gv, strict=True):
            want = g0[k][i] + 0.5 * (torch.zeros_like(v) if g is None else g)
            assert torch.allclose(g1[k][i], want, rtol=1e-4, atol=1e-6), k
    assert sum((g1[k] - g0[k]).abs().sum() for k in g0) > 0, "the prior must move the step"
    g_ref = reference.inner_gradients(prior, theta, frames)  # the written-out, per-task step
    assert all(torch.allclose(g_ref[k], g1[k], rtol=1e-4, atol=1e-6) for k in g1)
    prior.backward(frames, np.random.default_rng(0))
    assert all(p.grad is not None for p in prior.supervisor.parameters())
    base = identity(smoke_config())
    assert identity(smoke_config("options.view_prior=0.0")) == base
    assert identity(smoke_config("view_teacher.threshold=0.3")) == base  # test time only
    on = identity(smoke_config("options.view_prior=0.1"))
    assert on != identity(smoke_config("options.view_prior=0.1", "view_teacher.threshold=0.3"))



def _grads_after_backward(method, frames) -> dict[str, torch.Tensor]:
    for p in method.parameters():
        p.grad = None
    method.backward(frames, np.random.default_rng(0))
    return {n: (torch.zeros_like(p) if p.grad is None else p.grad.clone())
            for n, p in method.supervisor.named_parameters()}


def _policy_task_frames(method, frames):
    """``frames`` as a batch of training tasks that walked [0, 0], with P_exp's targets
    recorded for them, so that L_pol is not zero."""
    b, depth = frames.memory.shape[0], method.depth
    method.cost_table = torch.full((b, 4 ** depth), float("nan"), dtype=torch.float64)
    method.cost_table[:, method.trajectory_index([2, 1])] = 0.5
    frames.tasks, frames.actions = list(range(b)), [[0] * depth] * b
    return frames


def test_the_paper_form_keeps_the_policy_loss_out_of_the_supervisors_trunk() -> None:
    """options.policy_trains_trunk=false (the paper, lines 15-16): the trunk and the loss head
    get ∇ of L_det alone, exactly what Interactron-Rand (no L_pol) gives them; the policy's
    tokens and head get ∇ of L_pol alone. Under the authors' form (true) the trunk's gradient
    also holds L_pol's, and the policy's own parameters get the same gradient either way."""
    from interactron.options.outer import is_policy

    paper, frames = tiny_method("interactron", "adapt.alpha=0.05",
                                "options.policy_trains_trunk=false", dtype=torch.float64)
    authors, _ = tiny_method("interactron", "adapt.alpha=0.05",
                             "options.policy_trains_trunk=true", dtype=torch.float64)
    rand, _ = tiny_method("interactron-rand", "adapt.alpha=0.05", dtype=torch.float64)
    authors.load_state_dict(paper.state_dict())
    rand.load_state_dict(paper.state_dict(), strict=False)  # all but the policy's parameters
    g_paper = _grads_after_backward(paper, _policy_task_frames(paper, frames))
    g_authors = _grads_after_backward(authors, _policy_task_frames(authors, frames))
    g_rand = _grads_after_backward(rand, frames)
    trunk = [n for n in g_paper if not is_policy(n) and not n.startswith("loss_head")]
    assert trunk and set(g_rand) == {n for n in g_paper if not is_policy(n)}
    for n in g_rand:  # the trunk and the loss head: L_det's gradient alone
        torch.testing.assert_close(g_paper[n], g_rand[n], rtol=1e-12, atol=0)
    policy = [n for n in g_paper if is_policy(n)]
    assert policy and all(g_paper[n].abs().sum() > 0 for n in policy), "L_pol must train ρ"
    for n in policy:
        torch.testing.assert_close(g_paper[n], g_authors[n], rtol=1e-10, atol=1e-14)
    moved = [n for n in trunk if not torch.allclose(g_authors[n], g_rand[n])]
    assert len(moved) > len(trunk) // 2, "under the authors' form L_pol must reach the trunk"


def test_task_sum_is_the_sum_of_each_tasks_own_detection_loss() -> None:
    """options.outer_loss=task_sum (the paper's Σᵢ): θ's outer loss is Σᵢ L_det(θᵢ, f₀ᵢ), each
    task normalised by its own boxes; batch_mean divides the batch's summed terms by the batch's
    box count. With unequal box counts the two differ by more than the factor B."""
    from interactron.methods.base import frame, task_slice

    summed, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                 "options.outer_loss=task_sum", dtype=torch.float64)
    mean, _ = tiny_method("interactron-rand", "adapt.alpha=0.05", dtype=torch.float64)
    mean.load_state_dict(summed.state_dict())
    frames.targets[1] = [{k: v[:1] for k, v in t.items()} for t in frames.targets[1]]  # 3 vs 1
    logs_sum = summed.backward(frames, np.random.default_rng(0))
    logs_mean = mean.backward(frames, np.random.default_rng(0))
    theta_i = summed.adapt(summed.theta(), frames, create_graph=False)
    with torch.no_grad():
        out = frame(summed.decode(theta_i, frames, per_task=True), 0)
        own = [summed.detection_loss(task_slice(out, i), [t[0]]).item()
               for i, t in enumerate(frames.targets)]
        pooled = summed.detection_loss(out, [t[0] for t in frames.targets]).item()
    assert logs_sum["loss"] == pytest.approx(sum(own), rel=1e-10)
    assert logs_mean["loss"] == pytest.approx(pooled, rel=1e-10)
    assert logs_sum["loss"] / logs_mean["loss"] != pytest.approx(len(own), rel=1e-3)


def test_the_paper_presets_options_are_algorithm_1s() -> None:
    """configs/paper.yaml takes the paper's form of every departure: the hooks built from it
    are the paper's classes, not a subclass that changes them."""
    from interactron.config import load_config
    from interactron.options import hooks
    from interactron.options.inner import LearnedLoss, Step
    from interactron.options.outer import (
        BatchMean,
        FirstFrame,
        SecondOrderTheta,
        SplitSupervisor,
        TaskSum,
    )
    from interactron.options.trajectory import IFGA

    h = hooks(load_config(ROOT / "configs" / "paper.yaml"))
    assert type(h.inner_loss) is LearnedLoss and type(h.step) is Step
    assert type(h.theta_frame) is FirstFrame and type(h.theta_grad) is SecondOrderTheta
    assert type(h.trajectory) is IFGA and type(h.supervisor) is SplitSupervisor
    assert type(h.outer) is TaskSum
    cpu = hooks(load_config(ROOT / "configs" / "cpu.yaml"))
    assert type(cpu.outer) is BatchMean and type(cpu.supervisor) is not SplitSupervisor


def test_the_training_set_up_prepares_every_hook_of_the_method(
        smoke_store, smoke_detector, tmp_path, monkeypatch) -> None:
    """Before a fresh run's first step, train calls ``prepare`` of each of the method's seven
    hooks once, with its training stores, their caches, its detector and its cost table; a
    resumed run (whose state holds what they filled) prepares none."""
    from interactron import train as training
    from interactron.options import hook

    from .conftest import train_overrides

    calls: list = []
    monkeypatch.setattr(hook.Hook, "prepare", lambda self, setup: calls.append((self, setup)))
    built: list = []
    real = training.prepare

    def prepare(*args, **kwargs):  # the method the run builds, kept to compare
        made = real(*args, **kwargs)
        built.append(made[0])
        return made

    monkeypatch.setattr(training, "prepare", prepare)
    cfg = smoke_config(*train_overrides(smoke_store, smoke_detector, tmp_path),
                       "train.eval_every=0")
    training.train(cfg, "interactron", tmp_path / "run", progress=False, max_steps=0)
    method = built[0]
    assert [h for h, _ in calls] == list(method.hooks) and len(calls) == 7
    setup = calls[0][1]
    assert all(s is setup for _, s in calls), "one set-up for every hook"
    assert setup.detector is method.detector and setup.cost_table is method.cost_table
    assert [s.root for s in setup.stores] == [smoke_store]
    assert [c.num_tasks for c in setup.caches] == [method.cost_table.shape[0]]
    calls.clear()
    training.train(cfg, "interactron", tmp_path / "run", progress=False, max_steps=0)
    assert not calls, "a resumed run's state already holds what its hooks prepared"
