"""`interactron import-weights` (issue 50, part 2): the authors' DETR and Interactron files
become checkpoints that evaluate (load_method) and train (load_detector) read; a file that is
not what it claims is refused in one line naming the first mismatch."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from interactron.checkpoint import detector_of, load_detector
from interactron.cli import app
from interactron.config import load_config, with_values
from interactron.methods import load_method
from interactron.weights_import import (
    WeightsError,
    build_imported,
    detr_layout,
    import_weights,
    imported_config,
    interactron_layout,
)

from .authors_weights import random_state

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.yaml"
SMALL = {"sim": {"image_size": 64}, "detector": {"num_classes": 7, "num_queries": 5,
                                                 "enc_layers": 1, "dec_layers": 1},
         "supervisor": {"width": 64, "layers": 1}}  # the paper preset, but the ResNet, small


def quiet(line: str) -> None:
    """A report nobody reads."""


def paper(small: bool = False, method: str = "detector"):
    cfg = load_config(PAPER)
    cfg = with_values(cfg, SMALL, "small") if small else cfg
    return imported_config(cfg, method, quiet)


def authors_layout(cfg) -> dict[str, tuple[int, ...]]:
    return interactron_layout(cfg, cfg.detector.num_classes)


def empty(layout: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    """A state dict of ``layout`` with no storage: shapes are all a refusal looks at."""
    return {k: torch.empty(s, device="meta") for k, s in layout.items()}


def refusal(state: dict[str, torch.Tensor], method: str = "detector") -> str:
    cfg = paper(method=method)
    with pytest.raises(WeightsError) as err:
        build_imported(state, method, cfg, cfg.detector.num_classes, "their.pt", quiet)
    message = str(err.value)
    assert "\n" not in message
    return message


@pytest.fixture(scope="module")
def detr() -> dict[str, torch.Tensor]:
    """The paper preset's DETR in the official layout (no storage)."""
    cfg = paper()
    return empty(detr_layout(cfg, cfg.detector.num_classes))


def test_a_missing_key_is_named(detr) -> None:
    state = {k: v for k, v in detr.items() if k != "transformer.decoder.norm.weight"}
    assert "missing transformer.decoder.norm.weight" in refusal(state)


def test_an_unexpected_key_is_named(detr) -> None:  # a pre-norm DETR has an encoder norm
    state = {**detr, "transformer.encoder.norm.weight": torch.empty(256, device="meta")}
    assert "unexpected transformer.encoder.norm.weight" in refusal(state)


def test_a_wrong_shape_is_named(detr) -> None:
    state = {**detr, "query_embed.weight": torch.empty(100, 256, device="meta")}
    assert "query_embed.weight has shape (100, 256), the config expects (50, 256)" in refusal(
        state)


def test_another_class_count_names_the_fix(detr) -> None:  # official COCO DETR: 91 classes
    d = detr["class_embed.weight"].shape[1]
    state = {**detr, "class_embed.weight": torch.empty(92, d, device="meta"),
             "class_embed.bias": torch.empty(92, device="meta")}
    message = refusal(state)
    assert "91 classes + no-object, the config 1235" in message
    assert "--set detector.num_classes=91" in message


def test_no_detr_at_all() -> None:
    assert "holds no DETR-R50" in refusal({"foo.weight": torch.empty(3, device="meta")})


def test_interactron_files_are_checked_too() -> None:
    full = empty(authors_layout(paper(method="interactron")))
    missing = {k: v for k, v in full.items() if k != "fusion.model.head.weight"}
    assert "missing model.head.weight" in refusal(missing, "interactron")
    rand = {**full, "fusion.transformer.layers.0.linear1.weight": torch.empty(
        2048, 512, device="meta")}
    assert "Interactron-Rand's supervisor" in refusal(rand, "interactron")
    shape = {**full, "fusion.model.seq_pos_embed": torch.empty(1, 1805, 512, device="meta")}
    assert "model.seq_pos_embed has shape (1, 1805, 512)" in refusal(shape, "interactron")
    detector_only = {k: v for k, v in full.items() if k.startswith("detector.")}
    assert "holds a DETR alone" in refusal(detector_only, "interactron")


@pytest.mark.parametrize("method", ["multi-frame", "interactron-rand"])
def test_methods_whose_supervisor_differs_are_refused_in_one_line(method: str, detr) -> None:
    assert "import its detector alone with --method detector" in refusal(detr, method)


def test_the_cli_refuses_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.pt"
    torch.save({"model": {"foo.weight": torch.zeros(2)}}, bad)
    result = CliRunner().invoke(app, ["import-weights", str(bad), "--out",
                                      str(tmp_path / "out"), "-c", str(PAPER)])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and "holds no DETR-R50" in result.output


def test_help_has_an_example() -> None:
    result = CliRunner().invoke(app, ["import-weights", "--help"])
    words = " ".join(result.output.split())  # the help wraps at the terminal's width
    assert result.exit_code == 0 and "--method interactron --out" in words


def test_imported_checkpoints_are_read_by_evaluate_and_train(tmp_path: Path) -> None:
    """An authors' Interactron file (small sizes, the real ResNet-50) becomes a method
    checkpoint with its detector beside it; its detector alone a detector checkpoint."""
    cfg = paper(small=True, method="interactron")
    state = random_state(authors_layout(cfg))
    state["criterion.empty_weight"] = torch.ones(cfg.detector.num_classes + 1)
    path = tmp_path / "interactron.pt"
    torch.save({"model": state}, path)
    names = [f"c{i}" for i in range(cfg.detector.num_classes)]
    lines: list[str] = []
    small = with_values(load_config(PAPER), SMALL, "small")
    out = import_weights(path, "interactron", tmp_path / "run", small, names, lines.append)
    assert any(line.startswith("supervisor.head_activation: relu") for line in lines)
    assert "not imported: criterion.empty_weight (never read by the authors' Interactron " \
           "forward)" in lines
    method = load_method(out)  # what evaluate opens
    assert method.name == "interactron" and detector_of(out) == out / "detector"
    assert method.cfg.options.inner_clip == 0.01 and not method.cfg.supervisor.policy_causal
    query = state["detector.query_embed.weight"]
    assert torch.equal(method.detector.head.query_embed.weight, query)
    tokens = state["fusion.action_tokens"][0] + state["fusion.model.seq_pos_embed"][0, -5:]
    assert torch.equal(method.supervisor.policy_tokens.detach(), tokens)
    detector = import_weights(path, "detector", tmp_path / "det", small, names, quiet)
    det, det_cfg, meta = load_detector(detector)  # what train reads (train.detector)
    assert torch.equal(det.head.query_embed.weight, query) and meta["categories"] == names
    assert dataclasses.asdict(det_cfg.detector) == dataclasses.asdict(small.detector)
