"""The named departures from the paper an Interactron can take: each does what it says."""

import json

import numpy as np
import pytest
import torch

from interactron.methods.base import first_frame, frame
from interactron.models import attention
from interactron.reproduce import identity

from .conftest import smoke_config
from .test_methods import tiny_method

torch.set_num_threads(1)


def test_learned_alpha_starts_at_alpha_sets_the_step_and_gets_a_meta_gradient() -> None:
    method, frames = tiny_method("interactron-rand", "adapt.learned_alpha=true",
                                 "adapt.alpha=0.01")
    assert torch.allclose(method.log_alpha.exp(), torch.tensor(0.01))
    assert any(p is method.log_alpha for g in method.param_groups() for p in g["params"]
               if g["name"] == "supervisor")
    method.backward(frames, np.random.default_rng(0))
    assert method.log_alpha.grad is not None and method.log_alpha.grad.abs().sum() > 0
    theta = {k: v.detach() for k, v in method.theta().items()}
    g = method.inner_gradients(theta, frames, create_graph=False)
    k = sorted(theta)[0]
    with torch.no_grad():
        method.log_alpha[method.alpha_of[k]] = np.log(0.5)
    assert torch.allclose(method.inner_step(theta, g)[k], theta[k] - 0.5 * g[k])


def test_lr_alpha_gives_the_step_sizes_their_own_rate_and_moves_them_further() -> None:
    """train.lr_alpha puts log α in a group of its own; one optimiser step at a larger rate
    moves it further than the supervisor's rate does (Adam: about the rate per step)."""
    moved = {}
    for lr in (0.0, 0.05):
        method, frames = tiny_method("interactron-rand", "adapt.learned_alpha=true",
                                     f"train.lr_alpha={lr}", "train.lr_supervisor=0.001")
        groups = {g["name"]: g for g in method.param_groups()}
        mine = [g for g in groups.values() if any(p is method.log_alpha for p in g["params"])]
        assert len(mine) == 1
        assert mine[0]["name"] == ("step sizes" if lr else "supervisor")
        assert mine[0]["lr"] == (lr or 0.001)
        opt = torch.optim.Adam(method.param_groups())
        before = method.log_alpha.detach().clone()
        method.backward(frames, np.random.default_rng(0))
        opt.step()
        moved[lr] = (method.log_alpha.detach() - before).abs().max().item()
    assert moved[0.05] > 10 * moved[0.0] > 0, moved


def test_target_loss_moves_each_detection_along_its_proposed_correction() -> None:
    method, frames = tiny_method("interactron-rand", "supervisor.loss_form=target")
    assert hasattr(method.supervisor, "target_class")
    assert not hasattr(method.supervisor, "loss_head")
    theta = {k: v.detach() for k, v in method.theta().items()}
    g = method.inner_gradients(theta, frames, create_graph=False)
    assert all(v.abs().max() == 0 for v in g.values()), "zero corrections: no step at start"
    sup = method.supervisor
    torch.nn.init.normal_(sup.target_class[-1].weight, std=0.1)
    memory = frames.memory[0]
    out = method.decode_task(theta, memory, frames.ref[0])
    logits = out["logits"].detach().requires_grad_()
    args = (sup.pooled(memory)[None], out["embed"][None], logits[None], out["boxes"][None])
    (d_logits,) = torch.autograd.grad(sup.target_loss(*args)[0], logits)
    assert torch.allclose(d_logits, -sup.corrections(*args)[0][0], atol=1e-6)
    # a small step raises the logits it was told to raise
    before = frame(method.decode(theta, first_frame(frames), per_task=False), 0)["logits"]
    adapted = method.adapt(theta, frames, create_graph=False)
    after = frame(method.decode(adapted, first_frame(frames), per_task=True), 0)["logits"]
    with torch.no_grad():
        wanted = sup.corrections(sup.pooled(frames.memory), *[
            method.decode(theta, frames, per_task=False)[k] for k in ("embed", "logits",
                                                                       "boxes")])[0][:, 0]
    agree = ((after - before) * wanted).sum() / (wanted.norm() * (after - before).norm())
    assert agree > 0.2, f"cosine {agree:.3f}"


def test_first_frame_targets_ignore_later_frames_corrections() -> None:
    method, frames = tiny_method("interactron-rand", "supervisor.loss_form=target",
                                 "supervisor.target_frames=first")
    torch.nn.init.normal_(method.supervisor.target_class[-1].weight, std=0.1)
    theta = {k: v.detach() for k, v in method.theta().items()}
    memory = frames.memory[0]
    out = method.decode_task(theta, memory, frames.ref[0])
    logits = out["logits"].detach().requires_grad_()
    loss = method.supervisor.target_loss(method.supervisor.pooled(memory)[None],
                                         out["embed"][None], logits[None], out["boxes"][None])
    (d_logits,) = torch.autograd.grad(loss[0], logits)
    assert d_logits[0].abs().sum() > 0 and d_logits[1:].abs().sum() == 0


def test_two_inner_steps_take_the_second_from_where_the_first_ended() -> None:
    one, frames = tiny_method("interactron-rand", "adapt.alpha=0.05")
    two, _ = tiny_method("interactron-rand", "adapt.alpha=0.05", "adapt.steps=2")
    theta = {k: v.detach() for k, v in one.theta().items()}
    a, b = one.adapt(theta, frames, False), two.adapt(theta, frames, False)
    g2 = one.inner_gradients(a, frames, False, per_task=True)
    k = next(iter(a))
    assert torch.allclose(b[k], a[k] - 0.05 * g2[k], atol=1e-6)
    two.backward(frames, np.random.default_rng(0))  # the meta-step runs through both


def test_options_at_paper_values_leave_a_study_identity_as_it_was() -> None:
    plain = identity(smoke_config())
    assert "loss_form" not in plain["supervisor"] and "adapt" not in plain
    changed = identity(smoke_config("supervisor.loss_form=target", "adapt.steps=2"))
    assert changed["supervisor"]["loss_form"] == "target" and changed["adapt"]["steps"] == 2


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
        assert torch.equal(got.moves[i], want.moves[0])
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
    """adapt.view_prior = w: ∇θ of the inner loss is the learned loss's plus w × the view
    teacher's, for every task; φ still gets its meta-gradient; and the identity keeps the
    view teacher's knobs only where training reads them."""
    from interactron.methods.view_teacher import view_loss

    knobs = ("adapt.view_threshold=0.0", "adapt.view_floor=0.0")  # every query a label
    plain, frames = tiny_method("interactron-rand", *knobs)
    prior, _ = tiny_method("interactron-rand", *knobs, "adapt.view_prior=0.5")
    theta = {k: v.detach() for k, v in plain.theta().items()}
    g0 = plain.inner_gradients(theta, frames, create_graph=False)
    g1 = prior.inner_gradients(theta, frames, create_graph=False)
    for i in range(frames.memory.shape[0]):
        th = {k: v.clone().requires_grad_() for k, v in theta.items()}
        logits = plain.decode_task(th, frames.memory[i], frames.ref[i])["logits"]
        gv = torch.autograd.grad(view_loss(logits, plain.cfg.adapt), list(th.values()),
                                 allow_unused=True)
        for (k, v), g in zip(th.items(), gv, strict=True):
            want = g0[k][i] + 0.5 * (torch.zeros_like(v) if g is None else g)
            assert torch.allclose(g1[k][i], want, rtol=1e-4, atol=1e-6), k
    assert sum((g1[k] - g0[k]).abs().sum() for k in g0) > 0, "the prior must move the step"
    with attention.reference():  # the per-task (vmapped) path gives the same step
        g_ref = prior.inner_gradients(theta, frames, create_graph=False)
    assert all(torch.allclose(g_ref[k], g1[k], rtol=1e-4, atol=1e-6) for k in g1)
    prior.backward(frames, np.random.default_rng(0))
    assert all(p.grad is not None for p in prior.supervisor.parameters())
    base = identity(smoke_config())
    assert identity(smoke_config("adapt.view_prior=0.0")) == base
    assert identity(smoke_config("adapt.view_threshold=0.3")) == base  # test time only
    on = identity(smoke_config("adapt.view_prior=0.1"))
    assert on != identity(smoke_config("adapt.view_prior=0.1", "adapt.view_threshold=0.3"))
