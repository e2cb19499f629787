"""Torch views of the store: pretraining frames and frame 0 of tasks, with targets."""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from interactron.data.store import Frame, Store
from interactron.models.detr.box_ops import cxcywh_to_xyxy, xyxy_to_cxcywh


def target_from_frame(frame: Frame, image_size: int) -> dict[str, Tensor]:
    """DETR targets: labels (N,) and boxes (N, 4) as normalised (cx, cy, w, h)."""
    b = torch.as_tensor(frame.boxes, dtype=torch.float32).reshape(-1, 4) / image_size
    return {"labels": torch.as_tensor(frame.categories, dtype=torch.int64),
            "boxes": xyxy_to_cxcywh(b)}


class PretrainFrames(torch.utils.data.Dataset):
    """The store's pretraining frames as (uint8 image (H, W, 3), target); ``labels`` maps the
    store's category ids to a wider vocabulary's (:func:`vocabulary`), None: kept."""

    def __init__(self, store: Store, labels: Tensor | None = None) -> None:
        self.store, self.index, self.labels = store, store.pretrain_index(), labels

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, k: int) -> tuple[Tensor, dict[str, Tensor]]:
        shard, row = self.index[k]
        frame = self.store.file("pretrain", shard).frame(row)
        target = target_from_frame(frame, self.store.image_size)
        if self.labels is not None:
            target["labels"] = self.labels[target["labels"]]
        return torch.from_numpy(np.array(frame.rgb)), target


def vocabulary(evaluated: list[str], others: list[list[str]]) -> tuple[list[str], list[Tensor]]:
    """One label space over several stores: the ``evaluated`` categories first, with their
    ids unchanged (the task store's, which evaluation scores), then each other store's new
    names in the order met. Returns it and, for each of ``others``, its ids in it."""
    names = list(evaluated)
    for cats in others:
        names += [c for c in cats if c not in names]
    index = {c: i for i, c in enumerate(names)}
    return names, [torch.tensor([index[c] for c in cats], dtype=torch.int64) for cats in others]


class FirstFrames(torch.utils.data.Dataset):
    """Frame 0 of every task of a split as (uint8 image, target, COCO image id)."""

    def __init__(self, store: Store, split: str) -> None:
        self.store, self.split = store, split

    def __len__(self) -> int:
        return self.store.num_tasks(self.split)

    def __getitem__(self, i: int) -> tuple[Tensor, dict[str, Tensor], int]:
        frame = self.store.task(self.split, i).frame(0)
        return (torch.from_numpy(np.array(frame.rgb)),
                target_from_frame(frame, self.store.image_size), i + 1)


def batch_indices(step: int, batch: int, n: int, seed: int) -> list[int]:
    """Items of training step ``step``: consecutive slices of a per-epoch permutation of
    ``n`` items (a function of (seed, step), so a resumed run draws what it would have)."""
    out = []
    pos = step * batch
    while len(out) < batch:
        epoch, offset = divmod(pos, n)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100003 + epoch))
        take = perm[offset: offset + batch - len(out)].tolist()
        out += take
        pos += len(take)
    return out


def collate(batch: list[tuple]) -> tuple:
    """Stack images; keep targets (and anything after them) as lists."""
    images = torch.stack([b[0] for b in batch])
    return (images, *[[b[k] for b in batch] for k in range(1, len(batch[0]))])


def augment(images: Tensor, targets: list[dict[str, Tensor]], gen: torch.Generator,
            hflip: float, scale_jitter: float, colour_jitter: float
            ) -> tuple[Tensor, list[dict[str, Tensor]]]:
    """Random flip, zoom-in crop (resized back) and colour jitter of a uint8 (B, H, W, 3) batch.

    Returns float images in [0, 1] laid out (B, 3, H, W) and the moved, clipped boxes; boxes
    cropped to under a pixel are dropped.
    """
    b, h, w, _ = images.shape
    x = images.permute(0, 3, 1, 2).float() / 255.0
    out_images, out_targets = [], []
    for i in range(b):
        img, boxes, labels = x[i], targets[i]["boxes"].clone(), targets[i]["labels"]
        if torch.rand((), generator=gen) < hflip:
            img = img.flip(-1)
            boxes[:, 0] = 1 - boxes[:, 0]
        if scale_jitter > 0:
            s = 1 - scale_jitter * torch.rand((), generator=gen).item()
            ch, cw = max(1, round(h * s)), max(1, round(w * s))
            y0 = int(torch.randint(0, h - ch + 1, (), generator=gen))
            x0 = int(torch.randint(0, w - cw + 1, (), generator=gen))
            img = torch.nn.functional.interpolate(img[None, :, y0:y0 + ch, x0:x0 + cw], (h, w),
                                                  mode="bilinear", align_corners=False)[0]
            xy = cxcywh_to_xyxy(boxes) * torch.tensor([w, h, w, h])
            xy = xy - torch.tensor([x0, y0, x0, y0])
            xy = xy.clamp(min=0) / torch.tensor([cw, ch, cw, ch])
            xy = xy.clamp(max=1)
            keep = ((xy[:, 2] - xy[:, 0]) * w > 1) & ((xy[:, 3] - xy[:, 1]) * h > 1)
            xy, labels = xy[keep], labels[keep]
            boxes = xyxy_to_cxcywh(xy)
        if colour_jitter > 0:
            f = 1 + colour_jitter * (2 * torch.rand(3, generator=gen) - 1)
            img = img * f[0]  # brightness
            mean = img.mean()
            img = (img - mean) * f[1] + mean  # contrast
            grey = img.mean(0, keepdim=True)
            img = (img - grey) * f[2] + grey  # saturation
            img = img.clamp(0, 1)
        out_images.append(img)
        out_targets.append({"labels": labels, "boxes": boxes})
    return torch.stack(out_images), out_targets
