"""The learned policy: IFGA, the trajectory table, P_exp, causal policy tokens, exploration."""

from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.frames import TaskFrames

from .conftest import smoke_config, train_overrides
from .test_methods import B, F, tiny_method

torch.set_num_threads(1)


def test_ifga_is_zero_for_identical_gradients_and_positive_otherwise() -> None:
    method, frames = tiny_method("interactron", "adapt.alpha=0.01")
    g_det = method.detection_gradients(frames)
    assert torch.equal(method.ifga(frames, g_det), torch.zeros(B))
    shifted = {k: v.clone() for k, v in g_det.items()}
    first = next(iter(shifted))
    shifted[first][1].view(-1)[0] += 0.5  # task 1 only, one element, by 0.5
    ifga = method.ifga(frames, shifted)
    assert ifga[0].item() == 0.0 and abs(ifga[1].item() - 0.5) < 1e-6
    g_ada = method.inner_gradients(method.theta(), frames, create_graph=False)
    assert (method.ifga(frames, g_ada) > 0).all(), "a random supervisor cannot match L_det"


def expert_actions(method, task: int, actions: list[int]) -> list[int]:
    """P_exp's action after each prefix of ``actions`` (-1 where nothing was recorded)."""
    return [int(p.argmax()) if p.sum() > 0 else -1
            for p in method.expert_distribution(task, actions)]


def test_expert_policy_picks_the_lowest_recorded_completion() -> None:
    method, _ = tiny_method("interactron")  # depth F-1 = 2: 16 trajectories
    method.cost_table = torch.full((1, 16), float("nan"), dtype=torch.float64)
    for actions, cost in (((0, 1), 5.0), ((2, 3), 1.0), ((2, 0), 3.0), ((1, 1), 0.5)):
        method.cost_table[0, method.trajectory_index(list(actions))] = cost
    assert expert_actions(method, 0, [0, 0]) == [1, 1]  # best overall starts with 1; after 0 → 1
    assert expert_actions(method, 0, [2, 1]) == [1, 3]  # after 2, the best completion is 3
    assert expert_actions(method, 0, [3, 0]) == [1, -1]  # nothing recorded after 3
    method.cost_table[0, method.trajectory_index([1, 1])] = 9.0  # revisits overwrite
    assert expert_actions(method, 0, [0, 0]) == [2, 1]
    assert method.expert_distribution(0, [3, 0])[1].sum() == 0  # no target: no loss there
    method.cost_table[0, method.trajectory_index([3, 3])] = 1.0  # ties 2 → 3 exactly
    p = method.expert_distribution(0, [0, 0])
    assert p[0].tolist() == [0.0, 0.0, 0.5, 0.5] and p[1].tolist() == [0.0, 1.0, 0.0, 0.0]


def test_policy_loss_is_the_cross_entropy_to_p_exp_and_splits_ties() -> None:
    """L_pol: −log P_int of P_exp's action at each decision with a recorded completion, and
    with a tie the mean over the tied actions (no tie-break towards action 0)."""
    method, frames = tiny_method("interactron")
    b, depth = frames.memory.shape[0], method.depth
    method.cost_table = torch.full((b, 4 ** depth), float("nan"), dtype=torch.float64)
    method.cost_table[:, method.trajectory_index([2, 1])] = 1.0
    method.cost_table[:, method.trajectory_index([3, 0])] = 1.0  # first action: 2 or 3
    frames.tasks, frames.actions = list(range(b)), [[0, 0]] * b  # after 0: nothing recorded
    loss, logs = method.policy_loss(frames)
    logp = method.policy_logits(TaskFrames(frames.memory[:, :depth], frames.ref[:, :depth],
                                           [])).log_softmax(-1)
    want = -(0.5 * (logp[:, 0, 2] + logp[:, 0, 3])).mean()  # b decisions have a target
    assert torch.allclose(loss, want, rtol=1e-5), (loss, want)
    picks = logp[:, 0].argmax(-1)
    assert logs["policy_agreement"] == pytest.approx(float((picks >= 2).float().mean()))


def test_policy_tokens_cannot_see_later_frames() -> None:
    method, frames = tiny_method("interactron")
    n = F - 1  # decisions: after frames 0 .. n-1

    def logits_of(memory: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return method.policy_logits(TaskFrames(memory, frames.ref[:, :memory.shape[1]], []))

    logits = logits_of(frames.memory[:, :n])
    later = frames.memory[:, :n].clone()
    later[:, 1] += torch.randn_like(later[:, 1])
    changed = logits_of(later)
    assert logits.shape == (B, n, 4)
    torch.testing.assert_close(changed[:, 0], logits[:, 0], rtol=0, atol=0)
    assert not torch.allclose(changed[:, 1], logits[:, 1])
    torch.testing.assert_close(logits_of(frames.memory[:, :1]), logits[:, :1], rtol=1e-5,
                               atol=1e-6)


def test_exploration_visits_every_trajectory() -> None:
    method, _ = tiny_method("interactron")
    depth = 2
    for task in (0, 5):
        seen = [tuple(method.training_actions(task, e, depth, None)[0]) for e in range(16)]
        assert len(set(seen)) == 16
    assert [method.training_actions(0, e, depth, None) for e in range(3)] != \
        [method.training_actions(5, e, depth, None) for e in range(3)]
    four, _ = tiny_method("interactron", "train.explore_per_step=4")  # all 16 in 4 epochs
    walked = [tuple(a) for e in range(4) for a in four.training_actions(0, e, depth, None)]
    assert len(walked) == 16 and len(set(walked)) == 16


def test_policy_training_fills_the_table_and_it_survives_resume(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    from interactron.checkpoint import read_state
    from interactron.methods import load_method
    from interactron.train import train

    over = [*train_overrides(smoke_store, smoke_detector, tmp_path), "train.epochs=8",
            "train.eval_every=0", "train.average_last=1", "train.explore_per_step=2"]
    cfg = smoke_config(*over)
    out = tmp_path / "run"
    train(cfg, "interactron", out, max_steps=10, progress=False)
    state = read_state(out / "state.pt")
    table = state["model"]["cost_table"]
    assert 0 < int((~torch.isnan(table)).sum()) <= 10 * cfg.train.batch_size * 2
    train(cfg, "interactron", out, progress=False)
    train(cfg, "interactron", tmp_path / "straight", progress=False)
    a, b = load_method(out), load_method(tmp_path / "straight")
    assert torch.equal(a.cost_table.isnan(), b.cost_table.isnan())
    assert torch.equal(a.cost_table.nan_to_num(), b.cost_table.nan_to_num())
    assert not a.cost_table.isnan().any(), "8 epochs x 2 visit all 16 trajectories of a task"


def test_live_agent_follows_the_learned_policy(smoke_store: Path, smoke_detector: Path,
                                               tmp_path: Path) -> None:
    from interactron.agent import run_episode
    from interactron.methods import load_method
    from interactron.train import train

    over = [*train_overrides(smoke_store, smoke_detector, tmp_path), "train.epochs=1",
            "train.eval_every=0", "train.average_last=1"]
    train(smoke_config(*over), "interactron", tmp_path / "run", progress=False)
    model = load_method(tmp_path / "run")
    episode = run_episode(model, scene=3, seed=0)
    assert len(episode.actions) == model.depth and len(episode.frames) == model.depth + 1
    # the policy is deterministic (greedy): the same episode gives the same actions
    assert run_episode(model, scene=3, seed=0).actions == episode.actions
    assert {"render", "policy", "adapt_detect", "total"} <= set(episode.seconds)


def test_trajectory_counts_follow_the_tree_and_skip_frame_zero() -> None:
    """Reach along a trajectory: a miss counts once however many later states reach it, an
    object found at frame 0 is no miss, and rows are in the cost table's base-A order."""
    import numpy as np

    from interactron.data.reach import trajectory_counts, trajectory_states

    # depth 2, 2 actions: state 0 -a0-> 1, -a1-> 2; from 1: a0 -> 3, a1 -> 0; from 2: a0 -> 2
    # (blocked), a1 -> 4. Objects: 0 and 1 missed, 2 found by the detector at frame 0.
    transitions = np.array([[1, 2], [3, 0], [2, 4], [-1, -1], [-1, -1]])
    reached = np.zeros((5, 3), dtype=bool)
    larger = np.zeros((5, 3), dtype=bool)
    reached[1, 0] = reached[3, 0] = True  # object 0 twice along (a0, a0): counted once
    reached[4, [1, 2]] = larger[4, [1, 2]] = True  # object 2 is not a miss: seen, not reached
    larger[2, 2] = True
    table = {"missed": np.array([True, True, False]), "reached": reached | larger,
             "larger": larger, "transitions": transitions}
    counts = trajectory_counts(table, depth=2, n_actions=2)
    # rows: (a0,a0) states 1,3; (a0,a1) 1,0; (a1,a0) 2,2; (a1,a1) 2,4
    assert trajectory_states(transitions, 2, 2).tolist() == [[1, 3], [1, 0], [2, 2], [2, 4]]
    assert counts.tolist() == [[1, 0], [1, 0], [0, 1], [1, 2]]


def test_reach_cost_fills_the_whole_table_before_training_and_training_keeps_it(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """options.trajectory_cost=reach: every (task, trajectory) cost is known before the first
    step (P_exp exact), minus the misses reached; training does not overwrite it."""
    from interactron.checkpoint import load_detector
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.methods import load_method
    from interactron.options.reach import reach_costs
    from interactron.train import train

    over = [*train_overrides(smoke_store, smoke_detector, tmp_path), "train.eval_every=0",
            "options.trajectory_cost=reach"]
    cfg = smoke_config(*over)
    train(cfg, "interactron", tmp_path / "run", progress=False)
    table = load_method(tmp_path / "run").cost_table
    detector, _, _ = load_detector(smoke_detector)
    store = Store(smoke_store)
    want = reach_costs(store, "train", build_cache(detector, smoke_detector, store, "train",
                                                   cfg.train.feature_dtype), detector.eval(),
                       reuse=False)  # computed here, not read from what training kept
    assert not table.isnan().any() and torch.equal(table, want)
    assert (table <= 0).all() and (table < 0).any(), "some trajectory reaches something"
    rows = (table.amin(1, keepdim=True) == table).float().mean(1)  # ties of the best
    assert (rows < 1).any(), "the cost tells trajectories apart"


def test_reach_prepare_fills_the_table_with_what_the_labels_say_each_trajectory_reaches(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """options.trajectory_cost=reach: after the training set-up prepares the hooks, each
    (task, trajectory) costs minus the frame-0 misses it reaches minus SEEN_WEIGHT × the
    objects it shows larger, as the labelling counts them; under IFGA nothing is recorded."""
    from interactron import train as training
    from interactron.data.reach import task_table, trajectory_counts
    from interactron.options.reach import SEEN_WEIGHT

    over = train_overrides(smoke_store, smoke_detector, tmp_path)
    cfg = smoke_config(*over, "options.trajectory_cost=reach")
    method, store, cache, _ = training.prepare(cfg, "interactron", progress=False)
    assert method.cost_table.isnan().all()
    training.prepare_hooks(cfg, method, store, cache, progress=False)
    detector, n_actions = method.detector.eval(), cache.transitions.shape[1]
    counts = [trajectory_counts(task_table(store, "train", cache, detector, t), cache.depth,
                                n_actions) for t in range(cache.num_tasks)]
    want = torch.from_numpy(np.stack([-(c[:, 0] + SEEN_WEIGHT * c[:, 1]) for c in counts]))
    assert want.shape == method.cost_table.shape and torch.equal(method.cost_table, want)
    plain = smoke_config(*over)
    ifga, store, cache, _ = training.prepare(plain, "interactron", progress=False)
    training.prepare_hooks(plain, ifga, store, cache, progress=False)
    assert ifga.cost_table.isnan().all(), "IFGA's costs are recorded in training only"


def test_reach_costs_are_kept_beside_the_cache_and_read_back_for_the_same_detector(
        smoke_store: Path, smoke_detector: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The table is computed once a (detector, store): a second call reads it without scoring
    a task; a damaged file, or other detector weights, compute it afresh."""
    from interactron.checkpoint import load_detector
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.options import reach

    detector, _, _ = load_detector(smoke_detector)
    store = Store(smoke_store)
    cache = build_cache(detector, smoke_detector, store, "train", "float32")
    path = reach.costs_path(cache, detector)
    path.unlink(missing_ok=True)
    first = reach.reach_costs(store, "train", cache, detector)
    assert path.is_file()
    computed = reach.task_table

    def refuse(*args: object, **kwargs: object) -> None:
        raise AssertionError("the kept table should have been read")

    monkeypatch.setattr(reach, "task_table", refuse)
    assert torch.equal(reach.reach_costs(store, "train", cache, detector), first)
    monkeypatch.setattr(reach, "task_table", computed)
    path.write_bytes(b"not an array")
    assert torch.equal(reach.reach_costs(store, "train", cache, detector), first)
    assert np.load(path).shape == tuple(first.shape), "the damaged file is replaced"
    with torch.no_grad():
        next(detector.parameters()).add_(1.0)
    assert reach.costs_path(cache, detector) != path, "other weights, another table"


def test_the_adapted_loss_cost_is_each_tasks_frame0_loss_after_its_inner_step() -> None:
    """options.trajectory_cost=adapted_loss (the authors' cost): a trajectory costs the
    detection loss of frame 0 after the inner step on it, each task its own, and a larger
    step changes it."""
    from interactron.methods.base import first_frame, frame, task_slice

    method, frames = tiny_method("interactron", "adapt.alpha=0.05",
                                 "options.trajectory_cost=adapted_loss", dtype=torch.float64)
    theta = {k: v.detach() for k, v in method.theta().items()}
    g_ada = method.inner_gradients(theta, frames, create_graph=False)
    costs = method.trajectory_costs(frames, g_ada, None)
    stepped = {k: theta[k] - 0.05 * g_ada[k] for k in theta}
    with torch.no_grad():
        out = frame(method.decode(stepped, first_frame(frames), per_task=True), 0)
        want = [method.detection_loss(task_slice(out, i), [t[0]]).item()
                for i, t in enumerate(frames.targets)]
    assert costs.shape == (B,) and costs.tolist() == pytest.approx(want, rel=1e-10)
    unstepped = method.trajectory_costs(frames, {k: 0 * g for k, g in g_ada.items()}, None)
    assert not torch.allclose(costs, unstepped), "the inner step must move the cost"
