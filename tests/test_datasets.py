from pathlib import Path

import torch

from interactron.data.datasets import FirstFrames, PretrainFrames, augment
from interactron.data.store import Store


def test_augmentation_moves_boxes_with_the_pixels() -> None:
    img = torch.zeros(1, 64, 64, 3, dtype=torch.uint8)
    img[0, 10:30, 40:56] = 255  # a white block at x 40..56, y 10..30
    target = [{"labels": torch.tensor([3]),
               "boxes": torch.tensor([[48 / 64, 20 / 64, 16 / 64, 20 / 64]])}]
    for seed in range(20):
        gen = torch.Generator().manual_seed(seed)
        x, out = augment(img, target, gen, hflip=0.5, scale_jitter=0.3, colour_jitter=0.0)
        assert x.shape == (1, 3, 64, 64) and out[0]["labels"].tolist() == [3]
        cx, cy, w, h = (out[0]["boxes"][0] * 64).tolist()
        ys, xs = torch.nonzero(x[0, 0] > 0.5, as_tuple=True)
        # The bright pixels' extent equals the transformed box to within interpolation (1 px).
        x0, x1, y0, y1 = xs.min().item(), xs.max().item() + 1, ys.min().item(), ys.max().item() + 1
        assert abs(x0 - (cx - w / 2)) <= 1.5 and abs(x1 - (cx + w / 2)) <= 1.5
        assert abs(y0 - (cy - h / 2)) <= 1.5 and abs(y1 - (cy + h / 2)) <= 1.5


def test_colour_jitter_keeps_range_and_is_seeded() -> None:
    img = torch.randint(0, 256, (2, 32, 32, 3), dtype=torch.uint8)
    tgt = [{"labels": torch.zeros(0, dtype=torch.int64), "boxes": torch.zeros(0, 4)}] * 2
    a, _ = augment(img, tgt, torch.Generator().manual_seed(1), 0.5, 0.2, 0.4)
    b, _ = augment(img, tgt, torch.Generator().manual_seed(1), 0.5, 0.2, 0.4)
    assert torch.equal(a, b) and a.min() >= 0 and a.max() <= 1


def test_datasets_give_normalised_targets(smoke_store: Path) -> None:
    st = Store(smoke_store)
    image, target = PretrainFrames(st)[0]
    assert image.dtype == torch.uint8 and image.shape == (64, 64, 3)
    boxes = target["boxes"]
    assert len(boxes) >= 3 and (boxes >= 0).all() and (boxes <= 1).all()
    raw = st.file("pretrain", 0).frame(0).boxes
    assert torch.allclose(boxes[:, 0] * 64, torch.tensor((raw[:, 0] + raw[:, 2]) / 2))
    image, target, image_id = FirstFrames(st, "test")[1]
    assert image_id == 2 and len(target["labels"]) == len(st.task("test", 1).frame(0).boxes)
