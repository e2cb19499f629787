import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from interactron.checkpoint import CheckpointError, load_weights, read_checkpoint, save_checkpoint
from interactron.config import load_config
from interactron.models.detr.criterion import SetCriterion
from interactron.models.detr.detector import Detector, from_detr_state_dict
from interactron.models.detr.matcher import HungarianMatcher

from .conftest import ROOT, SMOKE, smoke_config

torch.set_num_threads(1)


def tiny(**changes) -> Detector:
    cfg = dataclasses.replace(smoke_config().detector, **changes)
    torch.manual_seed(0)
    return Detector(cfg, num_classes=5, image_size=64)


def targets(n_images: int = 2) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(1)
    out = []
    for _ in range(n_images):
        centre = torch.rand(3, 2, generator=g) * 0.6 + 0.2
        size = torch.rand(3, 2, generator=g) * 0.2 + 0.1
        out.append({"labels": torch.randint(0, 5, (3,), generator=g),
                    "boxes": torch.cat([centre, size], -1)})
    return out


@pytest.mark.parametrize("focal", [True, False])
def test_perfect_predictions_cost_nothing_and_matching_recovers_the_order(focal: bool) -> None:
    tgt = targets(1)
    perm = torch.tensor([2, 0, 1])
    q = 4
    boxes = torch.full((1, q, 4), 0.5)
    boxes[0, perm] = tgt[0]["boxes"]
    width = 5 if focal else 6
    logits = torch.full((1, q, width), -30.0)
    logits[0, perm, tgt[0]["labels"]] = 30.0
    if not focal:
        logits[0, 3, 5] = 30.0  # the spare query says "no object"
    matcher = HungarianMatcher(2, 5, 2, focal)
    (rows, cols), = matcher(logits, boxes, tgt)
    assert dict(zip(rows.tolist(), cols.tolist(), strict=True)) == {2: 0, 0: 1, 1: 2}
    crit = SetCriterion(5, matcher, 2, 5, 2, focal)
    terms = crit.single(logits, boxes, tgt, 3.0)
    assert terms["bbox"].item() == pytest.approx(0.0, abs=1e-6)
    assert terms["giou"].item() == pytest.approx(0.0, abs=1e-6)
    assert terms["class"].item() == pytest.approx(0.0, abs=1e-4)


@pytest.mark.parametrize("focal", [True, False])
def test_the_loss_splits_into_matched_and_unmatched_class_terms_and_boxes(focal: bool) -> None:
    """weighted_terms: its three parts add up to the criterion's loss (every decoder layer and
    the encoder's proposals), and the matched part moves only the matched queries' logits."""
    model = tiny(focal=focal)
    cfg = model.cfg
    crit = SetCriterion(5, HungarianMatcher(cfg.cost_class, cfg.cost_bbox, cfg.cost_giou,
                                            cfg.focal), cfg.cost_class, cfg.cost_bbox,
                        cfg.cost_giou, cfg.focal)
    out = model(torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0)))
    tgt = targets(2)
    parts = crit.weighted_terms(out, tgt)
    loss, _ = crit(out, tgt)
    assert set(parts) == {"class_matched", "class_unmatched", "boxes"}
    assert min(v.item() for v in parts.values()) > 0
    assert sum(parts.values()).item() == pytest.approx(loss.item(), rel=1e-5)
    logits = out["logits"]
    (grad,) = torch.autograd.grad(parts["class_matched"], logits, retain_graph=True)
    moved = grad.abs().sum(-1) > 0
    matched = torch.zeros_like(moved)
    for b, (rows, _) in enumerate(crit.matcher(logits, out["boxes"], tgt)):
        matched[b, rows] = True
    assert torch.equal(moved, matched)


@pytest.mark.parametrize("variant", [{}, {"two_stage": False, "encoder_loss": False,
                                          "anchor_queries": False, "focal": False}])
def test_loss_halves_when_overfitting_one_batch(variant: dict) -> None:
    model = tiny(**variant)
    cfg = model.cfg
    crit = SetCriterion(5, HungarianMatcher(cfg.cost_class, cfg.cost_bbox, cfg.cost_giou,
                                            cfg.focal), cfg.cost_class, cfg.cost_bbox,
                        cfg.cost_giou, cfg.focal)
    g = torch.Generator().manual_seed(0)
    images = torch.rand(2, 3, 64, 64, generator=g)
    tgt = targets(2)
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3)
    losses = []
    for _ in range(150):
        loss, _ = crit(model(images), tgt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < 0.5 * losses[0], (losses[0], losses[-1])


def test_second_order_gradient_through_decode_matches_finite_differences() -> None:
    # Iterative box refinement stops the gradient between layers on purpose (the reference
    # box is detached), so the true derivative that finite differences see differs from it:
    # check the exact second-order path with refinement off.
    model = tiny(box_refine=False).double()
    model.eval()
    memory = {k: v.detach() for k, v in model.encode(torch.rand(1, 3, 64, 64,
                                                                  dtype=torch.float64)).items()}
    names = list(model.adapted_parameters())
    base = [p.detach().clone() for p in model.adapted_parameters().values()]
    g = torch.Generator().manual_seed(3)
    weights = torch.randn(1, model.cfg.num_queries, 4, generator=g, dtype=torch.float64)

    def inner(out: dict) -> torch.Tensor:  # a smooth stand-in for the learned loss
        return (out["logits"] ** 2).mean() + (out["boxes"] * weights).sum()

    def outer(out: dict) -> torch.Tensor:  # a smooth stand-in for the detection loss
        return (out["boxes"] ** 2).sum() + out["logits"].sigmoid().mean()

    def meta_loss(tensors: list[torch.Tensor], create_graph: bool) -> torch.Tensor:
        params = dict(zip(names, tensors, strict=True))
        grads = torch.autograd.grad(inner(model.decode(memory, params)), tensors,
                                    create_graph=create_graph)
        adapted = {n: p - 0.1 * gr for n, p, gr in zip(names, tensors, grads, strict=True)}
        return outer(model.decode(memory, adapted))

    theta = [p.clone().requires_grad_(True) for p in base]
    analytic = torch.autograd.grad(meta_loss(theta, create_graph=True), theta)
    direction = [torch.randn(p.shape, generator=g, dtype=torch.float64) for p in base]
    eps = 1e-5

    def at(sign: float) -> float:
        shifted = [(p + sign * eps * d).requires_grad_(True) for p, d in
                   zip(base, direction, strict=True)]
        return meta_loss(shifted, create_graph=False).item()

    numeric = (at(1) - at(-1)) / (2 * eps)
    predicted = sum((a * d).sum() for a, d in zip(analytic, direction, strict=True)).item()
    assert predicted == pytest.approx(numeric, rel=1e-5)
    # The first-order approximation (no graph through the inner gradient) differs.
    first = [p.clone().requires_grad_(True) for p in base]
    params = dict(zip(names, first, strict=True))
    grads = torch.autograd.grad(inner(model.decode(memory, params)), first)
    adapted = {n: p - 0.1 * gr.detach() for n, p, gr in zip(names, first, grads, strict=True)}
    fo = torch.autograd.grad(outer(model.decode(memory, adapted)), first)
    fo_dot = sum((a * d).sum() for a, d in zip(fo, direction, strict=True)).item()
    assert abs(fo_dot - numeric) > 1e-3 * abs(numeric)


def test_decode_with_own_parameters_equals_module_call() -> None:
    model = tiny()
    model.eval()
    memory = model.encode(torch.rand(2, 3, 64, 64))
    a = model.decode(memory)
    b = model.decode(memory, model.adapted_parameters())
    assert torch.equal(a["logits"], b["logits"]) and torch.equal(a["boxes"], b["boxes"])
    assert a["embed"].shape == (2, model.cfg.num_queries, model.cfg.d_model)


def test_channels_last_convolutions_encode_exactly_as_contiguous_ones(tmp_path: Path) -> None:
    """The backbone's weights are stored NHWC (speed); the encoder memory is bit for bit what
    NCHW weights give, and a checkpoint holds them contiguous and loads them back equal."""
    model = tiny().eval()
    conv = model.backbone.stem[0].weight
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    nchw = tiny().eval()
    for m in (nchw.backbone, nchw.input_proj):
        for p in m.parameters():
            p.data = p.data.contiguous()
    x = torch.rand(3, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(model.encode(x)["memory"], nchw.encode(x)["memory"])
    save_checkpoint(tmp_path / "d", model, smoke_config(), {"step": 0})
    weights, _, _ = read_checkpoint(tmp_path / "d")
    assert weights["backbone.stem.0.weight"].is_contiguous()
    back = tiny()
    load_weights(back, weights, "d")
    assert torch.equal(back.backbone.stem[0].weight, conv)


def test_checkpoint_round_trip_and_clear_mismatch_errors(tmp_path: Path) -> None:
    model = tiny()
    model.eval()
    cfg = smoke_config()
    save_checkpoint(tmp_path / "ck", model, cfg, {"step": 3})
    weights, cfg2, meta = read_checkpoint(tmp_path / "ck")
    assert cfg2 == cfg and meta["step"] == 3
    other = tiny()
    torch.nn.init.normal_(other.head.class_embed.weight)
    load_weights(other, weights, "ck")
    other.eval()
    x = torch.rand(1, 3, 64, 64)
    assert torch.equal(model(x)["logits"], other(x)["logits"])
    more_classes = Detector(model.cfg, num_classes=9, image_size=64)
    with pytest.raises(CheckpointError,
                       match=r"class.* has shape \(5,\), the model expects \(9,\)"):
        load_weights(more_classes, weights, "ck")
    with pytest.raises(CheckpointError, match="does not fit this architecture"):
        load_weights(tiny(two_stage=False, encoder_loss=False), weights, "ck")
    with pytest.raises(CheckpointError, match="no checkpoint in"):
        read_checkpoint(tmp_path / "none")
    with pytest.raises(ValueError, match=r"images must be \(B, 64, 64, 3\)"):
        model.preprocess(torch.zeros(1, 32, 32, 3, dtype=torch.uint8))


def detr_r50_layout(num_classes: int = 91, queries: int = 100, d: int = 256,
                    ffn: int = 2048) -> dict[str, tuple[int, ...]]:
    """The key -> shape layout of facebookresearch/detr's DETR-R50 checkpoints."""
    shapes: dict[str, tuple[int, ...]] = {}

    def bn(prefix: str, n: int) -> None:
        for k in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.{k}"] = (n,)

    body = "backbone.0.body"
    shapes[f"{body}.conv1.weight"] = (64, 3, 7, 7)
    bn(f"{body}.bn1", 64)
    cin = 64
    for layer, (width, blocks) in enumerate(((64, 3), (128, 4), (256, 6), (512, 3)), 1):
        for b in range(blocks):
            p = f"{body}.layer{layer}.{b}"
            shapes[f"{p}.conv1.weight"] = (width, cin, 1, 1)
            bn(f"{p}.bn1", width)
            shapes[f"{p}.conv2.weight"] = (width, width, 3, 3)
            bn(f"{p}.bn2", width)
            shapes[f"{p}.conv3.weight"] = (width * 4, width, 1, 1)
            bn(f"{p}.bn3", width * 4)
            if b == 0:
                shapes[f"{p}.downsample.0.weight"] = (width * 4, cin, 1, 1)
                bn(f"{p}.downsample.1", width * 4)
            cin = width * 4

    def attn(prefix: str) -> None:
        shapes[f"{prefix}.in_proj_weight"] = (3 * d, d)
        shapes[f"{prefix}.in_proj_bias"] = (3 * d,)
        shapes[f"{prefix}.out_proj.weight"] = (d, d)
        shapes[f"{prefix}.out_proj.bias"] = (d,)

    def ffn_norms(prefix: str, norms: int) -> None:
        shapes.update({f"{prefix}.linear1.weight": (ffn, d), f"{prefix}.linear1.bias": (ffn,),
                       f"{prefix}.linear2.weight": (d, ffn), f"{prefix}.linear2.bias": (d,)})
        for n in range(1, norms + 1):
            shapes[f"{prefix}.norm{n}.weight"] = shapes[f"{prefix}.norm{n}.bias"] = (d,)

    for i in range(6):
        attn(f"transformer.encoder.layers.{i}.self_attn")
        ffn_norms(f"transformer.encoder.layers.{i}", 2)
        attn(f"transformer.decoder.layers.{i}.self_attn")
        attn(f"transformer.decoder.layers.{i}.multihead_attn")
        ffn_norms(f"transformer.decoder.layers.{i}", 3)
    shapes["transformer.decoder.norm.weight"] = shapes["transformer.decoder.norm.bias"] = (d,)
    shapes["class_embed.weight"], shapes["class_embed.bias"] = (num_classes + 1, d), (
        num_classes + 1,)
    for i, (a, b) in enumerate(((d, d), (d, d), (d, 4))):
        shapes[f"bbox_embed.layers.{i}.weight"], shapes[f"bbox_embed.layers.{i}.bias"] = (b, a), (
            b,)
    shapes["query_embed.weight"] = (queries, d)
    shapes["input_proj.weight"], shapes["input_proj.bias"] = (d, 2048, 1, 1), (d,)
    return shapes


def test_paper_preset_runs_and_loads_a_public_detr_layout() -> None:
    cfg = load_config(ROOT / "configs" / "paper.yaml").detector
    model = Detector(cfg, num_classes=117, image_size=300)
    assert model.num_classes == 1235 and model.grid == 19  # DC5: 19 x 19 = 361 tokens
    x = torch.rand(1, 3, 300, 300)
    out = model(x)
    assert out["logits"].shape == (1, 50, 1236) and out["boxes"].shape == (1, 50, 4)
    # the set loss runs over the head's 1235 classes although the data has 117 categories
    full = load_config(ROOT / "configs" / "paper.yaml")
    from interactron.models.detr.criterion import build_criterion

    targets = [{"labels": torch.tensor([3, 116]), "boxes": torch.tensor([[0.5, 0.5, 0.2, 0.2],
                                                                          [0.3, 0.6, 0.1, 0.3]])}]
    loss, _ = build_criterion(full.detector, 117)(out, targets)
    (loss + out["boxes"].sum()).backward()
    assert torch.isfinite(loss) and model.head.class_embed.weight.grad is not None
    # A randomly initialised state dict of the public DETR-R50 layout (COCO: 91 classes,
    # 100 queries) loads into the same architecture with those sizes.
    g = torch.Generator().manual_seed(0)
    public = {k: torch.randn(s, generator=g) for k, s in detr_r50_layout().items()}
    coco = Detector(dataclasses.replace(cfg, num_classes=91, num_queries=100), 91, 300)
    load_weights(coco, from_detr_state_dict(public), "detr-r50 layout")
    assert torch.equal(coco.head.query_embed.weight, public["query_embed.weight"])


def test_pretrain_resumes_after_kill_minus_9(smoke_store: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from interactron.pretrain import pretrain

    over = ["pretrain.iterations=40", "pretrain.checkpoint_every=4", "pretrain.eval_every=1000"]
    cmd = [sys.executable, "-m", "interactron", "pretrain", "-c", str(SMOKE), "--store",
           str(smoke_store), "--out", str(tmp_path / "killed")]
    for o in over:
        cmd += ["--set", o]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})
    meta = tmp_path / "killed" / "meta.json"
    deadline = time.time() + 120
    while time.time() < deadline and not meta.exists():
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    import json

    stopped = json.loads(meta.read_text())["step"]
    assert 0 < stopped < 40, "the kill should land mid-training"
    cfg = smoke_config(*over)
    pretrain(cfg, smoke_store, tmp_path / "killed", progress=False)
    pretrain(cfg, smoke_store, tmp_path / "straight", progress=False)
    a = load_file(str(tmp_path / "killed" / "model.safetensors"))
    b = load_file(str(tmp_path / "straight" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_metrics_agree_with_pycocotools(smoke_store: Path) -> None:
    import contextlib
    import io

    import numpy as np
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    from interactron.coco import area_ranges, coco_metrics, to_coco_results
    from interactron.data.store import Store

    st = Store(smoke_store)
    gt_path = st.coco_path("test_frame0")
    g = torch.Generator().manual_seed(0)
    random_dets, noisy_dets = [], []
    for i in range(st.num_tasks("test")):
        fr = st.task("test", i).frame(0)
        n = 30
        xy = torch.rand(n, 2, generator=g) * 48
        wh = torch.rand(n, 2, generator=g) * 16 + 2
        random_dets.append({"boxes": torch.cat([xy, xy + wh], -1),
                            "scores": torch.rand(n, generator=g),
                            "labels": torch.randint(0, len(st.categories), (n,), generator=g)})
        truth = torch.as_tensor(fr.boxes)  # ground truth jittered: a realistic detector
        jitter = truth + torch.randn(truth.shape, generator=g) * 1.5
        noisy_dets.append({"boxes": jitter, "scores": torch.rand(len(truth), generator=g),
                           "labels": torch.as_tensor(fr.categories)})
    ids = list(range(1, st.num_tasks("test") + 1))
    for dets in (random_dets, noisy_dets):
        results = to_coco_results(dets, ids)
        ours = coco_metrics(gt_path, results, st.image_size)
        with contextlib.redirect_stdout(io.StringIO()):
            gt = COCO(str(gt_path))
            ev = COCOeval(gt, gt.loadRes(results), "bbox")
            ev.params.areaRng = area_ranges(st.image_size)
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        ref = dict(zip(("AP", "AP50", "AP75", "APs", "APm", "APl"), ev.stats[:6], strict=True))
        for k, v in ref.items():
            assert ours[k] == pytest.approx(float(v), abs=1e-4), k
    assert np.isfinite(coco_metrics(gt_path, to_coco_results(noisy_dets, ids),
                                    st.image_size)["AP50"])


def test_box_conversions_are_inverse_and_targets_use_them() -> None:
    import numpy as np

    from interactron.data.datasets import target_from_frame
    from interactron.data.store import Frame
    from interactron.models.detr.box_ops import cxcywh_to_xyxy, xyxy_to_cxcywh

    xyxy = torch.tensor([[10.0, 20.0, 30.0, 60.0], [0.0, 0.0, 64.0, 64.0]])
    cxcywh = xyxy_to_cxcywh(xyxy)
    assert torch.equal(cxcywh, torch.tensor([[20.0, 40.0, 20.0, 40.0], [32.0, 32.0, 64, 64]]))
    assert torch.equal(cxcywh_to_xyxy(cxcywh), xyxy)
    frame = Frame(np.zeros((64, 64, 3), np.uint8), xyxy.numpy(), np.array([1, 2]),
                  np.array([7, 8]), np.array([800, 4096]))
    assert torch.equal(target_from_frame(frame, 64)["boxes"], cxcywh / 64)
    empty = Frame(frame.rgb, np.zeros((0, 4), np.float32), np.zeros(0, np.int64),
                  np.zeros(0, np.int64), np.zeros(0, np.int64))
    assert target_from_frame(empty, 64)["boxes"].shape == (0, 4)
