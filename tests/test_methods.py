"""Methods and meta-training: the inner step, the meta-gradient, options, averaging, resume."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from interactron.data.tree import follow
from interactron.frames import TaskFrames
from interactron.methods import build_method
from interactron.models.detr.criterion import build_criterion
from interactron.models.detr.detector import Detector

from .conftest import SMOKE, smoke_config, train_overrides

torch.set_num_threads(1)
B, F = 2, 3


def tiny_method(name: str, *overrides: str, dtype: torch.dtype = torch.float32):
    """A method around a random tiny detector, and frames of B tasks x F frames."""
    cfg = smoke_config(*overrides)
    torch.manual_seed(0)
    det = Detector(cfg.detector, 5, 64)
    method = build_method(name, cfg, det, build_criterion(cfg.detector, 5), F).to(dtype)
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        enc = det.encode(torch.randn(B * F, 3, 64, 64, generator=g, dtype=dtype))
    mem = enc["memory"].reshape(B, F, *enc["memory"].shape[1:])
    ref = enc["ref"].reshape(B, F, *enc["ref"].shape[1:])
    targets = [[{"labels": torch.randint(0, 5, (3,), generator=g),
                 "boxes": (torch.rand(3, 4, generator=g, dtype=dtype) * 0.3 + 0.2)}
                for _ in range(F)] for _ in range(B)]
    return method, TaskFrames(mem, ref, targets)


def train_supervisor_a_little(method, frames, steps: int = 3) -> None:
    """Move φ off its initialisation (some heads start at zero) with plain SGD on its grads."""
    for _ in range(steps):
        method.backward(frames, np.random.default_rng(0))
        with torch.no_grad():
            for p in method.supervisor.parameters():
                if p.grad is not None:
                    p -= 0.05 * p.grad.sign()


def test_alpha_zero_leaves_the_detector_as_it_was() -> None:
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.0")
    single, _ = tiny_method("single-frame")
    with torch.no_grad():
        a, b = method.predict(frames), single.predict(frames)
    assert torch.equal(a["logits"], b["logits"]) and torch.equal(a["boxes"], b["boxes"])
    stepping, _ = tiny_method("interactron-rand", "adapt.alpha=0.01")
    with torch.no_grad():
        c = stepping.predict(frames)
    assert not torch.allclose(c["logits"], b["logits"]), "a non-zero step must change θ"


def test_no_train_at_test_detects_with_the_unadapted_detector() -> None:
    skipping, frames = tiny_method("interactron", "adapt.alpha=0.05", "adapt.at_test=false")
    single, _ = tiny_method("single-frame")
    with torch.no_grad():
        torch.testing.assert_close(skipping.predict(frames)["logits"],
                                   single.predict(frames)["logits"], rtol=0, atol=0)


def test_inner_clip_bounds_every_element_of_the_step() -> None:
    free, frames = tiny_method("interactron-rand", "adapt.alpha=1.0", dtype=torch.float64)
    clipped, _ = tiny_method("interactron-rand", "adapt.alpha=1.0", "options.inner_clip=1e-4",
                             dtype=torch.float64)
    theta = {k: v.detach() for k, v in free.theta().items()}
    g = free.inner_gradients(theta, frames, create_graph=False)
    steps = {k: (theta[k] - clipped.adapt(theta, frames, False, g)[k]).abs() for k in theta}
    assert max(v.max().item() for v in steps.values()) <= 1e-4 * (1 + 1e-9)
    unclipped = {k: (theta[k] - free.adapt(theta, frames, False, g)[k]).abs() for k in theta}
    assert max(v.max().item() for v in unclipped.values()) > 1e-3, "the clip must bite"


@pytest.mark.parametrize("option", ["first", "random"])
def test_theta_frame_picks_the_frame_of_thetas_outer_loss(option: str) -> None:
    """options.theta_frame=random (the authors' code): θ's outer loss (the logged ``loss``) is
    L_det of the adapted detector on the frame the step's rng draws; first (paper): frame 0.
    φ's loss is on every frame either way."""
    from interactron.methods.base import flat, frame

    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                 f"options.theta_frame={option}", dtype=torch.float64)
    logs = method.backward(frames, np.random.default_rng(5))
    k = int(np.random.default_rng(5).integers(0, F)) if option == "random" else 0
    assert option == "first" or k != 0, "pick a seed that draws another frame than f0"
    theta_i = method.adapt(method.theta(), frames, create_graph=False)
    out = method.decode(theta_i, frames, per_task=True)
    with torch.no_grad():
        want = method.detection_loss(frame(out, k), [f[k] for f in frames.targets])
        every = method.detection_loss(flat(out), [f for t in frames.targets for f in t])
    assert logs["loss"] == pytest.approx(want.item(), rel=1e-9)
    assert logs["loss_all_frames"] == pytest.approx(every.item(), rel=1e-9)


def test_the_inner_step_changes_theta_only() -> None:
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.01")
    theta = method.theta()
    adapted = method.adapt(theta, frames, create_graph=False)
    head = {f"head.{k}" for k in theta}
    assert set(adapted) == set(theta)
    assert head == {n for n, p in method.detector.named_parameters() if p.requires_grad}
    moved = [k for k in theta if not torch.equal(adapted[k][0], theta[k])]
    assert len(moved) > len(theta) // 2
    frozen = {n: p.clone() for n, p in method.named_parameters() if not n.startswith(
        "detector.head.")}
    method.predict(frames)
    assert all(torch.equal(p, frozen[n]) for n, p in method.named_parameters() if n in frozen)


def test_vmapped_inner_step_equals_a_loop_over_tasks() -> None:
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.01")
    theta = {k: v.detach() for k, v in method.theta().items()}
    batched = method.adapt(theta, frames, create_graph=False)
    for i in range(B):
        one = TaskFrames(frames.memory[i:i + 1], frames.ref[i:i + 1], frames.targets[i:i + 1])
        single = method.adapt(theta, one, create_graph=False)
        for k in theta:
            torch.testing.assert_close(batched[k][i], single[k][0], rtol=1e-5, atol=1e-7)


def test_meta_gradient_of_phi_matches_finite_differences() -> None:
    from interactron.methods.base import flat

    # box refinement detaches the reference box between decoder layers (a deliberate stop-
    # gradient that finite differences would see through), so it is off here
    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                 "detector.box_refine=false", dtype=torch.float64)
    train_supervisor_a_little(method, frames)
    phi = list(method.supervisor.parameters())
    method.backward(frames, np.random.default_rng(0))
    grads = [torch.zeros_like(p) if p.grad is None else p.grad.clone() for p in phi]
    assert sum(g.abs().sum().item() for g in grads) > 0, "φ must receive a meta-gradient"
    g = torch.Generator().manual_seed(3)
    direction = [torch.randn(p.shape, generator=g, dtype=p.dtype) for p in phi]
    analytic = sum((gr * d).sum() for gr, d in zip(grads, direction, strict=True)).item()
    eps = 1e-6

    def objective(sign: float) -> float:
        with torch.no_grad():
            for p, d in zip(phi, direction, strict=True):
                p += sign * eps * d
        theta_i = method.adapt(method.theta(), frames, create_graph=True)
        out = method.decode(theta_i, frames, per_task=True)
        value = method.detection_loss(flat(out), [f for t in frames.targets for f in t]).item()
        with torch.no_grad():
            for p, d in zip(phi, direction, strict=True):
                p -= sign * eps * d
        return value

    numeric = (objective(1.0) - objective(-1.0)) / (2 * eps)
    assert analytic == pytest.approx(numeric, rel=1e-4)
    assert abs(analytic) > 1e-8


def test_theta_first_order_drops_the_second_order_term_of_thetas_gradient_only() -> None:
    first, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                "options.theta_first_order=true", dtype=torch.float64)
    second, _ = tiny_method("interactron-rand", "adapt.alpha=0.05", dtype=torch.float64)
    second.load_state_dict(first.state_dict())
    train_supervisor_a_little(second, frames)
    first.load_state_dict(second.state_dict())
    for m in (first, second):
        for p in m.parameters():
            p.grad = None
        m.backward(frames, np.random.default_rng(0))
    for a, b in zip(first.supervisor.parameters(), second.supervisor.parameters(),
                    strict=True):  # φ: the same second-order meta-gradient either way
        torch.testing.assert_close(a.grad, b.grad)
    # first order: θ's gradient is the plain gradient of L_det at θᵢ (no Hessian term),
    # summed over the tasks' own θᵢ
    from interactron.methods.base import frame

    theta = {k: v.detach() for k, v in first.theta().items()}
    adapted = {k: v.detach().requires_grad_(True) for k, v in
               first.adapt(theta, frames, create_graph=False).items()}
    out = first.decode(adapted, frames, per_task=True)
    loss = first.detection_loss(frame(out, 0), [f[0] for f in frames.targets])
    per_task = torch.autograd.grad(loss, list(adapted.values()))
    for p, g in zip(first.theta().values(), per_task, strict=True):
        torch.testing.assert_close(p.grad, g.sum(0))
    differs = [not torch.allclose(a.grad, b.grad) for a, b in
               zip(first.theta().values(), second.theta().values(), strict=True)]
    assert any(differs), "the second-order term must change θ's gradient"


def test_multi_frame_starts_as_the_single_frame_detector_and_learns() -> None:
    method, frames = tiny_method("multi-frame", "train.lr_supervisor=0.003")
    single, _ = tiny_method("single-frame")
    with torch.no_grad():
        a, b = method.predict(frames), single.predict(frames)
    torch.testing.assert_close(a["logits"], b["logits"])
    opt = torch.optim.Adam(method.param_groups())
    losses = []
    for _ in range(40):
        opt.zero_grad()
        losses.append(method.backward(frames, np.random.default_rng(0))["loss"])
        opt.step()
    assert losses[-1] < 0.5 * losses[0]


def test_random_policy_is_uniform_and_reproducible_per_seed() -> None:
    from interactron.evaluation import trajectory_rng

    method, _ = tiny_method("interactron-rand")

    def actions(seed: int, task: int) -> list[int]:
        rng = trajectory_rng(seed, task)
        return [method.next_action(None, rng) for _ in range(4)]

    a = [actions(0, t) for t in range(500)]
    b = [actions(0, t) for t in range(500)]
    c = [actions(1, t) for t in range(500)]
    assert a == b and a != c
    assert len({tuple(x) for x in a[:50]}) > 30, "tasks must not share one fixed sequence"
    counts = np.bincount(np.ravel(a), minlength=4) / 2000
    assert np.all(np.abs(counts - 0.25) < 0.04)
    tree = np.array([[1, 2, 0, 0], [1, 1, 1, 1], [2, 2, 2, 2]])  # a hand-made 3-state tree
    taken: list[int] = []
    states = method.trajectory(tree, 4, trajectory_rng(0, 7), taken=taken)
    assert states[0] == 0 and len(states) == 5 and states[1] == tree[0, a[7][0]]
    assert taken == a[7] and states == follow(tree, taken)  # the actions it took, in order


def test_weight_average_is_the_exact_mean() -> None:
    from interactron.train import WeightAverage

    g = torch.Generator().manual_seed(0)
    snaps = [{"w": torch.randn(3, 4, generator=g), "b": torch.randn(2, generator=g)}
             for _ in range(7)]
    avg = WeightAverage()
    for s in snaps[:3]:
        avg.add(s)
    avg = WeightAverage(avg.state())  # survives a checkpoint round trip
    for s in snaps[3:]:
        avg.add(s)
    for k in ("w", "b"):
        torch.testing.assert_close(avg.weights()[k], torch.stack([s[k] for s in snaps]).mean(0),
                                   rtol=0, atol=1e-6)


def test_feature_cache_matches_the_detector_on_images(smoke_store: Path,
                                                      smoke_detector: Path) -> None:
    from interactron.checkpoint import load_detector
    from interactron.data.features import build_cache
    from interactron.data.store import Store

    det, _, _ = load_detector(smoke_detector)
    store = Store(smoke_store)
    cache = build_cache(det, smoke_detector, store, "test", "float32", progress=False)
    task = store.task("test", 1)
    states = [0, int(task.transitions[0, 2])]
    frames = cache.gather([1], [states])
    images = torch.from_numpy(np.stack([task.frame(s).rgb for s in states]))
    with torch.no_grad():
        enc = det.encode(det.preprocess(images))
    torch.testing.assert_close(frames.memory[0], enc["memory"])
    torch.testing.assert_close(frames.ref[0], enc["ref"])
    assert torch.equal(frames.targets[0][1]["labels"],
                       torch.as_tensor(task.frame(states[1]).categories))
    assert np.array_equal(cache.tree(1), task.transitions)
    again = build_cache(det, smoke_detector, store, "test", "float32", progress=False)
    assert again.dir == cache.dir  # reused, not rebuilt
    half = build_cache(det, smoke_detector, store, "test", "float16", progress=False)
    torch.testing.assert_close(half.gather([1], [states]).memory, frames.memory, rtol=2e-3,
                               atol=2e-3)


def test_training_resumes_after_kill_minus_9(smoke_store: Path, smoke_detector: Path,
                                             tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from interactron.train import train

    over = [*train_overrides(smoke_store, smoke_detector, tmp_path),
            "train.epochs=12", "train.eval_every=0", "adapt.alpha=0.01"]
    killed = tmp_path / "killed"
    # Interactron: the meta-step of Interactron-Rand plus the policy and its trajectory table
    cmd = [sys.executable, "-m", "interactron", "train", "--method", "interactron", "-c",
           str(SMOKE), "--out", str(killed)]
    for o in over:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    meta = killed / "meta.json"
    deadline = time.time() + 120
    while time.time() < deadline and not (meta.exists() and json.loads(
            meta.read_text() or "{}").get("step", 0) >= 3):
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    stopped = json.loads(meta.read_text())["step"]
    assert 3 <= stopped < 24, "the kill should land mid-training"
    cfg = smoke_config(*over)
    train(cfg, "interactron", killed, progress=False)
    train(cfg, "interactron", tmp_path / "straight", progress=False)
    a = load_file(str(killed / "model.safetensors"))
    b = load_file(str(tmp_path / "straight" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k].nan_to_num(), b[k].nan_to_num())
                                        for k in a)
    table = a["cost_table"]  # NaN = never scored: the same pairs were scored in both runs
    assert torch.equal(table.isnan(), b["cost_table"].isnan()) and (~table.isnan()).sum() > 3
    assert json.loads(meta.read_text())["averaged_epochs"] == cfg.train.average_last


def test_train_evaluate_and_detect_from_python(smoke_store: Path, smoke_detector: Path,
                                               tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from interactron.cli import app
    from interactron.data.store import Store
    from interactron.methods import load_method

    over = train_overrides(smoke_store, smoke_detector, tmp_path)
    sets = [x for o in over for x in ("--set", o)]
    runner = CliRunner()
    for method in ("multi-frame", "interactron-rand"):
        res = runner.invoke(app, ["train", "--method", method, "-c", str(SMOKE), *sets])
        assert res.exit_code == 0, res.output
        run = tmp_path / method / "seed0"
        log = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
        assert log[-1]["averaged_epochs"] == 2 and "test_AP50" in log[-1]
        res = runner.invoke(app, ["evaluate", "--checkpoint", str(run), "--out",
                                  str(tmp_path / f"{method}.json")])
        assert res.exit_code == 0, res.output
        metrics = json.loads((tmp_path / f"{method}.json").read_text())
        assert metrics["method"] == method and 0 <= metrics["AP50"] <= 1
    res = runner.invoke(app, ["report", "--runs", str(tmp_path), "--out", str(tmp_path / "rep"),
                              "--detector", str(smoke_detector)])
    assert res.exit_code == 0, res.output
    summary = json.loads((tmp_path / "rep" / "results.json").read_text())["summary"]
    assert set(summary) == {"single-frame", "multi-frame", "interactron-rand"}
    assert summary["interactron-rand"]["AP50"] == pytest.approx(metrics["AP50"])  # last trained
    assert (tmp_path / "rep" / "curves.png").stat().st_size > 1000
    res = runner.invoke(app, ["run-agent", "--checkpoint", str(tmp_path / "interactron-rand" /
                                                                "seed0"),
                              "--out", str(tmp_path / "agent.png"), "--threshold", "0.0"])
    assert res.exit_code == 0, res.output
    assert "ground truth:" in res.output and "actions" in res.output
    from PIL import Image

    strip = Image.open(tmp_path / "agent.png")  # frozen, adapted, truth, then one per step
    assert strip.width > 4 * 64 and strip.height > 64
    res = runner.invoke(app, ["train", "--method", "single-frame", "-c", str(SMOKE)])
    assert res.exit_code == 2 and "cannot be trained" in res.output
    res = runner.invoke(app, ["evaluate", "--checkpoint", str(tmp_path / "multi-frame" /
                                                             "seed0"), "--method", "single-frame"])
    assert res.exit_code == 2 and "holds a multi-frame model" in res.output
    # the Python API: load, give an episode's frames, get frame 0's detections
    model = load_method(tmp_path / "interactron-rand" / "seed0")
    task = Store(smoke_store).task("test", 0)
    det = model.detect([task.frame(s).rgb for s in task.follow([0, 2])])
    assert det["boxes"].shape[1] == 4 and len(det["scores"]) == len(det["labels"]) > 0
    with pytest.raises(ValueError, match="must be"):
        model.detect([np.zeros((32, 32, 3), np.uint8)])


def test_cached_single_frame_evaluation_equals_the_image_path(smoke_store: Path,
                                                              smoke_detector: Path) -> None:
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.evaluation import evaluate_method, evaluate_single_frame
    from interactron.methods import load_method

    model = load_method(smoke_detector)
    store = Store(smoke_store)
    cache = build_cache(model.detector, smoke_detector, store, "test", "float32",
                        progress=False)
    a = evaluate_method(model, cache, store, "test", 0)
    b = evaluate_single_frame(model.detector, store, "test")
    assert a["AP50"] == pytest.approx(b["AP50"], abs=1e-6)
    assert dataclasses.is_dataclass(model.cfg)


def test_nan_gradients_are_skipped_then_training_stops_with_a_clear_message(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    import shutil

    from interactron.checkpoint import load_detector
    from interactron.data.features import build_cache
    from interactron.data.store import Store
    from interactron.integrity import read_json, sealed_json, sha256
    from interactron.train import TrainingError, train

    detector = tmp_path / "detector"  # a private copy whose cached features get corrupted
    shutil.copytree(smoke_detector, detector, ignore=shutil.ignore_patterns("features"))
    det, _, _ = load_detector(detector)
    cache = build_cache(det, detector, Store(smoke_store), "train", "float16", progress=False)
    memory = np.load(cache.dir / "memory.npy", mmap_mode="r+")
    memory[:] = np.nan  # fault injection: every training frame is broken (by the detector,
    memory.flush()  # so the cache vouches for what it holds)
    del memory
    meta = read_json(cache.dir / "meta.json", "")
    meta["files"]["memory.npy"] = sha256(cache.dir / "memory.npy")
    (cache.dir / "meta.json").write_bytes(sealed_json(meta))
    over = [*train_overrides(smoke_store, detector, tmp_path), "train.max_bad_steps=3",
            "train.eval_every=0"]
    with pytest.raises(TrainingError, match="3 steps in a row"):
        train(smoke_config(*over), "interactron-rand", tmp_path / "run", progress=False)
    log = [json.loads(x) for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [e["skipped_step"] for e in log if "skipped_step" in e] == [1, 2, 3]


def test_a_supervisor_holds_only_the_heads_its_method_uses() -> None:
    held = {}
    for name in ("multi-frame", "interactron-rand", "interactron"):
        method, _ = tiny_method(name)
        held[name] = {n.split(".")[0] for n, _ in method.supervisor.named_parameters()}
        groups = {g["name"] for g in method.param_groups()}
        assert groups == {"detector", "supervisor"} | ({"policy"} if name == "interactron"
                                                       else set()), name
    assert held["multi-frame"] >= {"fuse_class", "fuse_box"}
    assert not held["multi-frame"] & {"loss_head", "policy_head", "policy_tokens"}
    assert "loss_head" in held["interactron-rand"]
    assert not held["interactron-rand"] & {"fuse_class", "fuse_box", "policy_head"}
    assert held["interactron"] - held["interactron-rand"] == {"policy_head", "policy_tokens"}
    # the parts every method holds start from the same random values whatever it keeps
    a, _ = tiny_method("multi-frame")
    b, _ = tiny_method("interactron")
    for n, p in a.supervisor.named_parameters():
        if not n.startswith("fuse"):
            assert torch.equal(p, b.supervisor.get_parameter(n)), n


def test_a_second_seed_trains_and_is_scored_on_the_presets_store(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    """The seeds of a study share the store their preset collected (with seed 0): a run of
    seed 1 trains on it, differs from seed 0's, and evaluates on it."""
    from typer.testing import CliRunner

    from interactron.cli import app

    sets = [x for o in train_overrides(smoke_store, smoke_detector, tmp_path)
            for x in ("--set", o)]
    runner = CliRunner()
    weights = {}
    for seed in (0, 1):
        out = tmp_path / f"seed{seed}"
        res = runner.invoke(app, ["train", "--method", "multi-frame", "-c", str(SMOKE), *sets,
                                  "--set", f"seed={seed}", "--out", str(out)])
        assert res.exit_code == 0, res.output
        res = runner.invoke(app, ["evaluate", "--checkpoint", str(out), "--store",
                                  str(smoke_store), "--out", str(tmp_path / f"{seed}.json")])
        assert res.exit_code == 0, res.output
        assert json.loads((tmp_path / f"{seed}.json").read_text())["seed"] == seed
        from safetensors.torch import load_file
        weights[seed] = load_file(out / "model.safetensors")
    assert any(not torch.equal(weights[0][k], weights[1][k]) for k in weights[0])



@pytest.mark.parametrize("refine", [False, True])
def test_thetas_meta_gradient_is_the_true_forwards_only_without_box_refinement(
        refine: bool) -> None:
    """The paper's DETR (no box refinement, configs/paper.yaml) has the exact meta-gradient of
    θ: it matches central finite differences of the meta-objective. With refinement (the CPU
    preset) the detector detaches the reference box between decoder layers, as Deformable DETR
    does, so autograd's gradient is that of a surrogate and finite differences of the true
    forward differ from it (docs/design.md, departures from Algorithm 1)."""
    from interactron.methods.base import frame

    method, frames = tiny_method("interactron-rand", "adapt.alpha=0.05",
                                 f"detector.box_refine={str(refine).lower()}",
                                 dtype=torch.float64)
    gen = torch.Generator().manual_seed(3)
    with torch.no_grad():  # a box head off its zero start, as a pretrained one is
        last = method.detector.head.bbox_embed.layers[-1]
        last.weight.copy_(0.1 * torch.randn(last.weight.shape, generator=gen))
    train_supervisor_a_little(method, frames)
    method.zero_grad(set_to_none=True)
    method.backward(frames, np.random.default_rng(0))
    theta = method.theta()
    direction = {k: torch.randn(v.shape, generator=gen, dtype=v.dtype) for k, v in theta.items()}
    analytic = sum((theta[k].grad * d).sum() for k, d in direction.items()).item()

    def objective(sign: float) -> float:
        th = {k: v.detach() + sign * 1e-6 * direction[k] for k, v in theta.items()}
        th_i = method.adapt(th, frames, create_graph=False)
        out = method.decode(th_i, frames, per_task=True)
        return method.detection_loss(frame(out, 0), [f[0] for f in frames.targets]).item()

    with torch.no_grad():
        numeric = (objective(1.0) - objective(-1.0)) / 2e-6
    if refine:
        assert abs(analytic - numeric) > 1e-3 * abs(numeric), "refinement's stop-gradient"
    else:
        assert analytic == pytest.approx(numeric, rel=1e-6)
