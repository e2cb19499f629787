"""The detector: ``encode`` (backbone + encoder, frozen in meta-training) and ``decode``
(decoder + heads: the parameters Interactron adapts, callable with an explicit parameter dict).

One config covers plain DETR (softmax + no-object class, learned query embeddings, DETR's
parameter layout) and the published remedies that make it converge on a CPU budget, each a
switch: sigmoid focal classification, learned 4-D anchor queries with iterative box
refinement, a dense Hungarian loss on the encoder tokens, and two-stage query selection.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor, nn
from torch.func import functional_call

from interactron.config import DetectorConfig
from interactron.models.detr.backbone import ResNet50, SmallBackbone
from interactron.models.detr.box_ops import cxcywh_to_xyxy, inverse_sigmoid
from interactron.models.detr.position import grid_position, sine_embed
from interactron.models.detr.transformer import MLP, DecoderLayer, Encoder

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class Decoder(nn.Module):
    """DETR's decoder: layers plus the shared output norm."""

    def __init__(self, cfg: DetectorConfig) -> None:
        super().__init__()
        self.layers = nn.ModuleList(DecoderLayer(cfg.d_model, cfg.n_heads, cfg.ffn_dim,
                                                 cfg.dropout) for _ in range(cfg.dec_layers))
        self.norm = nn.LayerNorm(cfg.d_model)


class DetrHead(nn.Module):
    """Decoder + class and box heads: maps encoder memory to per-query predictions."""

    def __init__(self, cfg: DetectorConfig, num_classes: int) -> None:
        super().__init__()
        d, q = cfg.d_model, cfg.num_queries
        self.cfg = cfg
        self.decoder = Decoder(cfg)
        self.class_embed = nn.Linear(d, num_classes if cfg.focal else num_classes + 1)
        self.bbox_embed = MLP(d, d, 4, 3)
        nn.init.zeros_(self.bbox_embed.layers[-1].weight)
        nn.init.zeros_(self.bbox_embed.layers[-1].bias)
        if cfg.focal:  # start with a low foreground probability (RetinaNet prior)
            nn.init.constant_(self.class_embed.bias, -4.6)
        self.query_embed = nn.Embedding(q, d)
        if cfg.anchor_queries:
            self.ref_point_head = MLP(2 * d, d, d, 2)  # sine(4-D anchor) -> query position
            if not cfg.two_stage:
                anchors = torch.rand(q, 4) * torch.tensor([1.0, 1.0, 0.3, 0.3]) + torch.tensor(
                    [0.0, 0.0, 0.05, 0.05])
                self.anchors = nn.Parameter(inverse_sigmoid(anchors))

    def forward(self, memory: dict[str, Tensor]) -> dict[str, Any]:
        mem, pos = memory["memory"], memory["pos"]
        b = mem.shape[0]
        cfg = self.cfg
        queries = self.query_embed.weight[None].expand(b, -1, -1)
        if cfg.anchor_queries:
            ref = memory["ref"] if cfg.two_stage else self.anchors.sigmoid()[None].expand(b, -1, -1)
            tgt = queries
        else:
            ref, tgt = None, torch.zeros_like(queries)
        outputs = []
        for layer in self.decoder.layers:
            query_pos = (self.ref_point_head(sine_embed(ref, cfg.d_model // 2))
                         if ref is not None else queries)
            tgt = layer(tgt, query_pos, mem, pos)
            hs = self.decoder.norm(tgt)
            delta = self.bbox_embed(hs)
            if ref is not None and cfg.box_refine:
                boxes = (delta + inverse_sigmoid(ref)).sigmoid()
                ref = boxes.detach()
            elif ref is not None:
                boxes = (delta + inverse_sigmoid(ref)).sigmoid()
            else:
                boxes = delta.sigmoid()
            outputs.append({"logits": self.class_embed(hs), "boxes": boxes, "embed": hs})
        out = dict(outputs[-1])
        if cfg.aux_loss:
            out["aux"] = outputs[:-1]
        return out


class Detector(nn.Module):
    """DETR with the encode / decode split Interactron needs."""

    def __init__(self, cfg: DetectorConfig, num_classes: int, image_size: int) -> None:
        super().__init__()
        self.evaluated = num_classes  # the data's categories: the head's first ids
        if cfg.num_classes:
            if cfg.num_classes < num_classes:
                raise ValueError(f"detector.num_classes {cfg.num_classes} is below the data's "
                                 f"{num_classes} categories")
            num_classes = cfg.num_classes
        self.cfg, self.num_classes, self.image_size = cfg, num_classes, image_size
        if cfg.backbone == "small":
            self.backbone: nn.Module = SmallBackbone(list(cfg.backbone_channels))
        else:
            self.backbone = ResNet50(cfg.dilation)
        self.grid = image_size
        for _ in range(self.backbone.stride.bit_length() - 1):  # each stride-2 layer: ceil(n/2)
            self.grid = -(-self.grid // 2)
        self.input_proj = nn.Conv2d(self.backbone.out_channels, cfg.d_model, 1)
        self.encoder = Encoder(cfg.enc_layers, cfg.d_model, cfg.n_heads, cfg.ffn_dim,
                               cfg.dropout)
        self.register_buffer("pos", grid_position(self.grid, self.grid, cfg.d_model,
                                                  cfg.position), persistent=False)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
                             persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
                             persistent=False)
        if cfg.two_stage or cfg.encoder_loss:
            d = cfg.d_model
            self.enc_output = nn.Sequential(nn.Linear(d, d), nn.LayerNorm(d))
            self.enc_class = nn.Linear(d, num_classes if cfg.focal else num_classes + 1)
            self.enc_bbox = MLP(d, d, 4, 3)
            nn.init.zeros_(self.enc_bbox.layers[-1].weight)
            nn.init.zeros_(self.enc_bbox.layers[-1].bias)
            if cfg.focal:
                nn.init.constant_(self.enc_class.bias, -4.6)
            cells = (torch.arange(self.grid, dtype=torch.float32) + 0.5) / self.grid
            yy, xx = torch.meshgrid(cells, cells, indexing="ij")
            wh = torch.full_like(xx, 2.0 / self.grid)
            grid_anchors = torch.stack([xx, yy, wh, wh], -1).reshape(-1, 4)
            self.register_buffer("grid_anchors", inverse_sigmoid(grid_anchors), persistent=False)
        self.head = DetrHead(cfg, num_classes)
        # the convolutions' weights stored NHWC: oneDNN then runs them without reordering them
        # at every call (the small backbone ~1.3x faster on one thread, the same values)
        self.backbone.to(memory_format=torch.channels_last)
        self.input_proj.to(memory_format=torch.channels_last)

    def preprocess(self, images: Tensor) -> Tensor:
        """uint8 (B, H, W, 3) -> normalised float (B, 3, H, W)."""
        if images.shape[1:] != (self.image_size, self.image_size, 3):
            raise ValueError(f"images must be (B, {self.image_size}, {self.image_size}, 3) "
                             f"uint8, got {tuple(images.shape)}")
        return self.normalize(images.permute(0, 3, 1, 2).float() / 255.0)

    def normalize(self, x: Tensor) -> Tensor:
        """Float images in [0, 1] (B, 3, H, W) -> ImageNet-normalised input."""
        return (x - self.mean) / self.std

    def encode(self, images: Tensor) -> dict[str, Tensor]:
        """Backbone + encoder on normalised images (B, 3, H, W): the frozen, cacheable part."""
        x = self.backbone(images.contiguous(memory_format=torch.channels_last))
        feats = self.input_proj(x).flatten(2).transpose(1, 2)
        pos = self.pos[None].expand(feats.shape[0], -1, -1)
        memory = self.encoder(feats, pos)
        out = {"memory": memory, "pos": pos}
        if hasattr(self, "enc_output"):
            e = self.enc_output(memory)
            logits = self.enc_class(e)
            boxes = (self.enc_bbox(e) + self.grid_anchors).sigmoid()
            out["enc_logits"], out["enc_boxes"] = logits, boxes
            if self.cfg.two_stage:
                score = logits.sigmoid().max(-1).values if self.cfg.focal else \
                    logits.softmax(-1)[..., :-1].max(-1).values
                k = min(self.cfg.num_queries, score.shape[1])
                top = score.topk(k, dim=1).indices
                out["ref"] = torch.gather(boxes, 1, top[..., None].expand(-1, -1, 4)).detach()
        return out

    def adapted_parameters(self) -> dict[str, Tensor]:
        """θ: the decoder + head parameters, as a name -> tensor dict for ``decode``."""
        return dict(self.head.named_parameters())

    def decode(self, memory: dict[str, Tensor], params: dict[str, Tensor] | None = None
               ) -> dict[str, Any]:
        """Decoder + heads on ``encode``'s output; ``params`` (θ, names as in
        :meth:`adapted_parameters`) replace the module's own through a functional call.

        ``memory`` holds ``memory`` (B, L, d) and ``pos`` (B, L, d), and with two-stage query
        selection ``ref`` (B, Q, 4). It returns a dict with:

        - ``logits``: (B, Q, C) class logits (C = classes for sigmoid focal, classes + 1 with
          the no-object class last for softmax);
        - ``boxes``: (B, Q, 4) normalised (cx, cy, w, h) in [0, 1];
        - ``embed``: (B, Q, d) the last decoder layer's (normed) query embeddings;
        - ``aux`` (with ``aux_loss``): a list, one dict of the same three keys per earlier
          decoder layer.

        B images, L = grid² encoder tokens of width d = ``d_model``, Q = ``num_queries``.
        """
        if params is None:
            return self.head(memory)
        return functional_call(self.head, params, (memory,))

    def forward(self, images: Tensor) -> dict[str, Any]:
        """Full pass on normalised images, with the encoder's dense predictions for the loss."""
        memory = self.encode(images)
        out = self.decode(memory)
        if self.cfg.encoder_loss and "enc_logits" in memory:
            out["enc"] = {"logits": memory["enc_logits"], "boxes": memory["enc_boxes"]}
        return out

    @torch.no_grad()
    def detections(self, out: dict[str, Any], max_detections: int | None = None
                   ) -> list[dict[str, Tensor]]:
        """Top-scoring detections per image: boxes (xyxy pixels), scores, labels. No NMS.
        Only the data's categories are detected: a head wider than them (a mixed pretraining's
        vocabulary, the paper's 1235 LVIS classes) scores the rest, which nothing evaluates."""
        k_max = max_detections or self.cfg.max_detections
        logits, boxes = out["logits"], out["boxes"]
        results = []
        for lg, bx in zip(logits, boxes, strict=True):
            if self.cfg.focal:
                prob = lg[:, :self.evaluated].sigmoid()
                k = min(k_max, prob.numel())
                scores, flat = prob.flatten().topk(k)
                query, labels = flat // prob.shape[1], flat % prob.shape[1]
            else:
                scores, labels = lg.softmax(-1)[:, :self.evaluated].max(-1)
                k = min(k_max, len(scores))
                scores, query = scores.topk(k)
                labels = labels[query]
            xyxy = cxcywh_to_xyxy(bx[query]).clamp(0, 1) * self.image_size
            results.append({"boxes": xyxy, "scores": scores, "labels": labels})
        return results


DETR_PREFIXES = (
    ("backbone.0.body.", "backbone.body."),
    ("transformer.encoder.", "encoder."),
    ("transformer.decoder.", "head.decoder."),
    ("class_embed.", "head.class_embed."),
    ("bbox_embed.", "head.bbox_embed."),
    ("query_embed.", "head.query_embed."),
    ("input_proj.", "input_proj."),
)


def from_detr_state_dict(state: dict[str, Tensor]) -> dict[str, Tensor]:
    """Rename a public DETR checkpoint's keys (``model`` entry) to this detector's layout."""
    out = {}
    for key, value in state.items():
        for src, dst in DETR_PREFIXES:
            if key.startswith(src):
                out[dst + key[len(src):]] = value
                break
        else:
            raise KeyError(f"unexpected DETR checkpoint key '{key}'")
    return out
