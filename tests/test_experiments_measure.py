"""Each experiment's ``measure`` run on the smoke store: the rows it returns are the ones its
docstring names, and a figure that a wrong computation would move lands where it must (a zero
step gains nothing, a step size of 0 is the unadapted model, the true gradient descends)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from interactron.experiments.results import read_result

from .conftest import SMOKE, smoke_config, train_overrides


@pytest.fixture(scope="module")
def reach_run(smoke_store: Path, smoke_detector: Path, tmp_path_factory) -> Path:
    """A one-epoch smoke Interactron whose policy imitates reach (its cost table is full)."""
    from interactron.train import train

    out = tmp_path_factory.mktemp("reach")
    over = [*train_overrides(smoke_store, smoke_detector, out), "train.epochs=1",
            "train.eval_every=0", "train.average_last=1", "options.trajectory_cost=reach"]
    train(smoke_config(*over), "interactron", out / "run", progress=False)
    return out / "run"


@pytest.fixture(scope="module")
def other_store(tmp_path_factory) -> Path:
    """The smoke preset's test tasks in scenes no smoke checkpoint has as its test split."""
    from interactron.data.collect import collect

    root = tmp_path_factory.mktemp("other") / "val"
    collect(smoke_config("sim.n_train_scenes=5", "collect.n_pretrain_frames=0",
                         "collect.n_train_tasks=0"), root, workers=0, progress=False)
    return root


def smoke_yaml(tmp_path: Path, store: Path, *lines: str) -> Path:
    """A config of the smoke preset reading ``store`` (and ``lines`` more YAML)."""
    path = tmp_path / "smoke_here.yaml"
    path.write_text("\n".join([f"extends: {SMOKE}", f"store: {store}", *lines]) + "\n")
    return path


def test_detector_ablation_pretrains_each_variant_with_its_switches(
        smoke_store: Path, tmp_path: Path) -> None:
    from interactron.experiments.detector_ablation import VARIANTS, measure

    result = measure(str(smoke_yaml(tmp_path, smoke_store)), 2, tmp_path / "runs")
    assert [(r["name"], r["metric"]) for r in result.rows] == [
        (name, m) for name, _ in VARIANTS for m in ("AP50", "AP")]
    assert all(0.0 <= r["value"] <= 1.0 for r in result.rows) and result.extra["steps"] == 2
    plain = yaml.safe_load((tmp_path / "runs" / "variant0" / "config.yaml").read_text())
    preset = yaml.safe_load((tmp_path / "runs" / "variant4" / "config.yaml").read_text())
    assert not plain["detector"]["focal"] and not plain["detector"]["two_stage"]
    assert preset["detector"]["focal"] and preset["detector"]["two_stage"]
    assert plain["pretrain"]["iterations"] == preset["pretrain"]["iterations"] == 2


def test_inner_step_the_true_gradient_descends_and_every_part_is_a_row(
        smoke_store: Path, smoke_detector: Path, tmp_path: Path) -> None:
    from interactron.experiments.ceilings import STEP_ALPHAS
    from interactron.experiments.inner_step import SUBSETS, measure

    result = measure(str(smoke_yaml(tmp_path, smoke_store)), str(smoke_detector), 2)
    assert len(result.rows) == len(SUBSETS) * 2 * len(STEP_ALPHAS)
    change = {r["name"]: r["value"] for r in result.rows}
    smallest = f"decoder + heads (paper), true f0 gradient, alpha {min(STEP_ALPHAS):g}"
    assert change[smallest] < 0  # a small enough step along the true gradient descends
    assert all(np.isfinite(v) for v in change.values())


def test_gradient_alignment_a_zero_made_gradient_gains_nothing(
        other_store: Path, smoke_detector: Path) -> None:
    from interactron.experiments.gradient_alignment import measure

    result = measure([], str(smoke_detector), str(other_store), curve=[(0.0, 0.0), (1.0, 1.0)])
    gains = {r["name"]: r for r in result.rows}
    assert set(gains) == {"cosine 0, norm ratio 0", "cosine 1, norm ratio 1"}
    zero = gains["cosine 0, norm ratio 0"]
    assert zero["metric"] == "AP50 gain"
    assert zero["value"] == zero["ci_low"] == zero["ci_high"] == 0.0  # θ did not move


def test_gradient_alignment_cosines_of_a_learned_loss_are_cosines(
        reach_run: Path, smoke_store: Path, smoke_detector: Path) -> None:
    from interactron.experiments.gradient_alignment import measure

    result = measure([str(reach_run)], str(smoke_detector), str(smoke_store), tasks=2)
    rows = {r["name"].partition(": ")[2]: r for r in result.rows}
    assert set(rows) == {"cosine, all of θ", "cosine, class head",
                         "frame-0 loss gained by the learned step",
                         "frame-0 loss gained by the true-gradient step"}
    for name in ("cosine, all of θ", "cosine, class head"):
        assert -1.0 <= rows[name]["ci_low"] <= rows[name]["value"] <= rows[name]["ci_high"] <= 1.0
    assert rows["frame-0 loss gained by the true-gradient step"]["value"] > 0


def test_policy_imitation_measures_reach_after_each_chosen_epoch(
        reach_run: Path, smoke_store: Path, smoke_detector: Path, finished_run: Path) -> None:
    from interactron.experiments.flags import FlagError
    from interactron.experiments.policy_imitation import measure

    args = (str(smoke_detector), str(smoke_store), str(smoke_store), "policy", 1e-3)
    result = measure(str(reach_run), *args, 2, {2}, 2)
    names = [r["name"] for r in result.rows]
    assert names == ["random policy (exact mean)", "the policy after epoch 0",
                     "the policy after epoch 2"]
    assert all(0.0 <= r["value"] <= 1.0 for r in result.rows)
    tasks = smoke_config().collect.n_test_tasks
    assert all(sum(r["first_actions"]) == tasks for r in result.rows[1:])
    with pytest.raises(FlagError, match="full cost table"):
        measure(str(finished_run), *args, 1, {1}, 2)  # a multi-frame run has no policy


def test_test_time_step_scores_each_step_size_on_the_training_tasks(
        finished_run: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from interactron.experiments import test_time_step
    from interactron.experiments.scoring import Scorer

    scored: list[tuple[float, str, int | None]] = []
    method = Scorer.method

    def spy(self, model, cache, seed, limit=None):  # what each row was scored with
        scored.append((model.cfg.pseudo_label.lr, self.split, limit))
        return method(self, model, cache, seed, limit=limit)

    monkeypatch.setattr(Scorer, "method", spy)
    result = test_time_step.measure("multi-frame-pseudo-label", [str(finished_run)],
                                    [0.0, 10.0], 1)
    assert scored == [(0.0, "train", 1), (10.0, "train", 1)]
    assert [(r["name"].rpartition(" ")[2], r["metric"]) for r in result.rows] == [
        ("0", "AP50"), ("0", "AP"), ("10", "AP50"), ("10", "AP")]
    assert all(r["name"].startswith("seed0, ") and 0.0 <= r["value"] <= 1.0
               for r in result.rows)


def test_trajectory_costs_scores_every_pick_on_every_task(reach_run: Path) -> None:
    from interactron.experiments.trajectory_costs import measure

    result = measure([str(reach_run)], 0, 8)
    rows = {r["name"].removeprefix(f"{reach_run}: "): r for r in result.rows if r["metric"]
            in ("rank correlation", "share")}
    assert -1.0 <= rows["Spearman correlation of IFGA and adapted loss, mean"]["value"] <= 1.0
    share = rows["tasks whose best trajectories agree"]["value"]
    tasks = smoke_config().collect.n_test_tasks
    assert share * tasks == pytest.approx(round(share * tasks)) and 0.0 <= share <= 1.0
    picks = {r["name"].removeprefix(f"{reach_run}: ") for r in result.rows
             if r["metric"] == "AP50"}
    assert picks == {"random trajectory", "lowest IFGA", "lowest adapted loss",
                     "the model's policy"}


def test_unseen_scenes_reads_each_kept_evaluation_into_its_rows(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from interactron.experiments.unseen_scenes import ROWS, main

    monkeypatch.chdir(tmp_path)
    runs = tmp_path / "kept"
    runs.mkdir()
    for i, name in enumerate(ROWS):  # kept evaluations: read, not rescored
        gain = {m: {"gain": 0.01 * i, "lo": -0.01, "hi": 0.02 * i + 0.01}
                for m in ("AP", "AP50", "AP75")}
        (runs / f"{name}.json").write_text(json.dumps(
            {"AP50": 0.5 + 0.01 * i, "against": {"method": "single-frame", "gain": gain}}))
    out = tmp_path / "unseen.json"
    main(["--scenes", "test", "--checkpoints", "ck", "--runs", str(runs), "--out", str(out)])
    result = read_result(out)
    assert len(result.rows) == 4 * len(ROWS)
    ap50 = {r["name"]: r["value"] for r in result.rows if r["metric"] == "AP50"}
    assert ap50 == {name: pytest.approx(0.5 + 0.01 * i) for i, name in enumerate(ROWS)}
    tent = next(r for r in result.rows if r["name"].startswith("tent over")
                and r["metric"] == "AP50 gain")
    assert tent["value"] == pytest.approx(100 * 0.01 * list(ROWS).index("tent"))
    assert not (runs / "reach.json").exists()  # the test split has no policy reach row
