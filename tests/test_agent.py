"""The live agent from the command line: every episode drawn, blocked moves marked, panels
labelled by what the method does, scenes checked; report and show defaults."""

from pathlib import Path

import pytest
from PIL import Image
from typer.testing import CliRunner

from interactron.agent import run_episode
from interactron.cli import app
from interactron.methods import load_method
from interactron.sim import make_simulator

from .conftest import smoke_config, train_overrides

runner = CliRunner()


@pytest.fixture(scope="module")
def rand_run(smoke_store: Path, smoke_detector: Path, tmp_path_factory) -> Path:
    from interactron.train import train

    out = tmp_path_factory.mktemp("agent")
    over = [*train_overrides(smoke_store, smoke_detector, out), "train.epochs=1",
            "train.eval_every=0", "train.average_last=1"]
    train(smoke_config(*over), "interactron-rand", out / "run", progress=False)
    return out / "run"


def test_every_episode_is_a_row_of_the_picture(rand_run: Path, tmp_path: Path) -> None:
    png = tmp_path / "agent.png"
    res = runner.invoke(app, ["run-agent", "--checkpoint", str(rand_run), "--episodes", "2",
                              "--out", str(png), "--threshold", "0.0"])
    assert res.exit_code == 0, res.output
    scenes = [ln for ln in res.output.splitlines() if ln.startswith("scene ")]
    assert [s.split(":")[0] for s in scenes] == ["scene 3", "scene 4"]
    assert all("adapt_detect" in s for s in scenes)
    assert f"wrote {png}" in res.output
    with Image.open(png) as im:  # frozen, adapted, truth, 2 steps; 64 px frames at 2x
        assert im.size == (5 * 128, 2 * 128 + 16)


def test_a_blocked_move_is_recorded(rand_run: Path) -> None:
    model = load_method(rand_run)

    class Walls:  # the real simulator, but every move is blocked
        def __init__(self, sim):
            self.sim = sim

        def __getattr__(self, name):
            return getattr(self.sim, name)

        def step(self, action) -> bool:
            return False

    sim = make_simulator(model.cfg.sim)
    try:
        ep = run_episode(model, 3, 0, Walls(sim))
    finally:
        sim.close()
    assert ep.blocked == [True] * len(ep.actions) and len(ep.actions) == 2
    assert all(m.endswith(" (blocked)") for m in ep.moves())
    assert all((f == ep.frames[0]).all() for f in ep.frames), "nobody moved"


def test_a_method_that_does_not_adapt_only_detects(smoke_detector: Path, tmp_path: Path
                                                   ) -> None:
    res = runner.invoke(app, ["run-agent", "--checkpoint", str(smoke_detector), "--out",
                              str(tmp_path / "d.png")])
    assert res.exit_code == 0, res.output
    line = next(ln for ln in res.output.splitlines() if ln.startswith("scene 3"))
    assert "detect " in line and "adapt_detect" not in line and "actions none" in line
    assert load_method(smoke_detector).does == "the detector on frame 0 alone"


def test_the_default_picture_is_named_for_the_checkpoints_world_and_method(
        smoke_detector: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Without --out the sheet goes to runs/agent/WORLD-METHOD.png (WORLD: the store's name),
    so that another preset's run of the same method does not overwrite it."""
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["run-agent", "--checkpoint", str(smoke_detector)])
    assert res.exit_code == 0, res.output
    world = Path(load_method(smoke_detector).cfg.store).name
    assert (tmp_path / "runs" / "agent" / f"{world}-single-frame.png").is_file()
    assert f"wrote runs/agent/{world}-single-frame.png" in res.output


@pytest.mark.parametrize(("args", "message"), [
    (["--scene", "0"], "scene 0 is a training scene; the test scenes are 3..4"),
    (["--scene", "500"], "scene 500 is no scene; the test scenes are 3..4"),
    (["--episodes", "3"], "3 episodes from scene 3 run past the last test scene"),
])
def test_run_agent_refuses_scenes_outside_the_test_split(smoke_detector: Path, args: list[str],
                                                         message: str) -> None:
    res = runner.invoke(app, ["run-agent", "--checkpoint", str(smoke_detector), *args])
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output


def test_report_without_runs_fails_in_one_line(tmp_path: Path) -> None:
    for runs, message in ((tmp_path / "nothing", "does not exist"),
                          (tmp_path, "no finished run in")):
        res = runner.invoke(app, ["report", "--runs", str(runs), "--out", str(tmp_path / "r")])
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and message in lines[0], res.output
    assert not (tmp_path / "r").exists(), "a failed report leaves no folder behind"


def test_pictures_go_under_runs_by_default(smoke_store: Path, tmp_path: Path,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["show", str(smoke_store), "--max-frames", "2"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "runs" / "show" / f"{smoke_store.name}_test_0.png").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["runs"]

