"""What every method is: choose actions · adapt · predict frame 0 · fill gradients for training.

A method owns a pretrained :class:`Detector` (its decoder + heads are θ, everything before is
frozen and read from the feature cache) and, where it has one, a :class:`Supervisor` (φ).
Frames reach a method as :class:`TaskFrames`: B tasks × F frames of encoder memory, frame 0
first. Per-task parameters (θᵢ after an inner step) are handled with ``torch.func.vmap`` over
tasks, so a batch of tasks is one batched computation rather than a Python loop.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from torch import Tensor, nn
from torch.func import functional_call, grad, vmap

from interactron.config import Config
from interactron.frames import TaskFrames
from interactron.models.detr.criterion import SetCriterion, Total
from interactron.models.detr.detector import Detector
from interactron.models.supervisor import Supervisor
from interactron.options.inner import sgd_step
from interactron.options.outer import is_policy, rows

Params = dict[str, Tensor]
ADAPTED = {"decoder_and_heads": ("",),  # every decoder + head parameter (the paper)
           "decoder_and_class_head": ("decoder.", "class_embed."),
           "decoder_and_heads_no_in_proj": ("",)}  # the authors' code: see NOT_ADAPTED
NOT_ADAPTED = {"decoder_and_heads_no_in_proj": ("in_proj_weight", "in_proj_bias")}  # name ends
FramesOf = Callable[[list[int]], TaskFrames]


class StoredTasks(Protocol):
    """What a method reads of stored tasks (the feature cache gives it): each task's action
    tree and the frames of its states."""

    depth: int

    def tree(self, task: int) -> np.ndarray: ...

    def gather(self, tasks: list[int], states: list[list[int]]) -> TaskFrames: ...


@dataclass(frozen=True)
class Reduction:
    """How a method that holds one slice of a batch sees the whole batch; the trainer hands it
    over. ``total`` sums a number over every slice (a loss's normaliser, a logged sum) and
    ``gather`` lists one record of every slice in batch order. Alone: the identity."""

    total: Total
    gather: Callable[[Any], list[Any]]


alone = Reduction(total=lambda x: x, gather=lambda x: [x])  # one process holds the batch


class Method(nn.Module):
    """Base class: the single-frame detector's behaviour, overridden piece by piece."""

    name = "base"
    does = "the detector on frame 0 alone"  # what its detections are, for pictures
    uses_supervisor = False
    adapts = False  # whether it adapts the detector on each episode before detecting
    learns_loss = False  # whether it adapts on a learned loss (what adapt.at_test switches off)

    def __init__(self, cfg: Config, detector: Detector, criterion: SetCriterion) -> None:
        super().__init__()
        self.cfg, self.detector, self.criterion = cfg, detector, criterion
        keep, skip = ADAPTED[cfg.adapt.theta], NOT_ADAPTED.get(cfg.adapt.theta, ())
        for name, p in detector.named_parameters():
            p.requires_grad_(name.startswith("head.") and name[5:].startswith(keep)
                             and not name.endswith(skip))

    def train(self, mode: bool = True) -> Method:
        """Training mode for θ and φ; the frozen backbone + encoder always run in eval mode
        (batch-norm statistics and dropout there are as they were in pretraining)."""
        super().train(mode)
        for name, module in self.detector.named_children():
            if name != "head":
                module.eval()
        return self

    # --- policy -------------------------------------------------------------------------
    moves = False  # a single-frame method takes no action
    looks = False  # whether the policy needs the frames seen so far (random ones do not)
    n_actions = 4  # MoveAhead, MoveBack, RotateLeft, RotateRight

    def next_action(self, frames: TaskFrames, rng: np.random.Generator) -> int:
        """The action to take after the frames seen so far (one task, F ≤ n frames)."""
        raise NotImplementedError(f"{self.name} does not move")

    def trajectory(self, tree: np.ndarray, depth: int, rng: np.random.Generator,
                   frames_of: FramesOf | None = None, taken: list[int] | None = None
                   ) -> list[int]:
        """States visited (frame 0 first) following the policy for ``depth`` steps in ``tree``;
        ``frames_of(states)`` gives the frames a learned policy looks at; the actions chosen
        are appended to ``taken`` (states alone do not tell them: a blocked move stays put)."""
        states = [0]
        if self.moves and self.cfg.adapt.repeat_first_frame:
            return states * (depth + 1)
        for _ in range(depth if self.moves else 0):
            frames = frames_of(states) if frames_of is not None and self.looks else None
            action = self.next_action(frames, rng)
            if taken is not None:
                taken.append(action)
            states.append(int(tree[states[-1], action]))
        return states

    def rollout(self, cache: StoredTasks, task: int, rng: np.random.Generator,
                taken: list[int] | None = None) -> list[int]:
        """States visited (frame 0 first) following the policy in the stored tree of ``task``,
        the frames seen so far read from ``cache``: what the method does on a stored task
        (its actions appended to ``taken``)."""
        return self.trajectory(cache.tree(task), cache.depth, rng,
                               lambda states: cache.gather([task], [states]), taken)

    def training_actions(self, task: int, epoch: int, depth: int, rng: np.random.Generator
                         ) -> list[list[int]] | None:
        """Trajectories to take in training: the first is trained on, any others are only
        explored (scored). None: follow the policy, as at test time."""
        return None

    # --- detector pieces ----------------------------------------------------------------
    def theta(self) -> Params:
        """θ: the adapted parameters (``adapt.theta`` of the decoder + heads), by name."""
        return {k: v for k, v in self.detector.adapted_parameters().items() if v.requires_grad}

    def decode_task(self, params: Params | None, memory: Tensor, ref: Tensor | None
                    ) -> dict[str, Any]:
        """Decode one task's F frames (memory (F, L, d)) with ``params`` (None: the detector's
        own weights, without the cost of a functional call)."""
        m = {"memory": memory, "pos": self.detector.pos.expand(memory.shape[0], -1, -1)}
        if ref is not None:
            m["ref"] = ref
        if params is None:
            return self.detector.head(m)
        return functional_call(self.detector.head, params, (m,))

    def decode(self, params: Params | None, frames: TaskFrames, per_task: bool
               ) -> dict[str, Any]:
        """Outputs (B, F, Q, ·) for every frame; ``per_task``: params carry a leading B dim;
        ``params`` None: the detector's own weights."""
        if frames.memory.shape[0] == 1:  # one task: no vmap
            one = {k: v[0] for k, v in params.items()} if per_task else params
            return _lead(self.decode_task(one, frames.memory[0], None if frames.ref is None
                                          else frames.ref[0]))
        ref_dim = 0 if frames.ref is not None else None
        return vmap(self.decode_task, in_dims=(0 if per_task else None, 0, ref_dim),
                    randomness="different")(params, frames.memory, frames.ref)

    # --- what the trainer and evaluator call --------------------------------------------
    def predict(self, frames: TaskFrames) -> dict[str, Any]:
        """Frame-0 outputs (B, Q, ·) after whatever adaptation the method does."""
        return frame(self.decode(self.theta(), first_frame(frames), per_task=False), 0)

    @torch.no_grad()
    def detect(self, images: list[np.ndarray] | np.ndarray, max_detections: int | None = None
               ) -> dict[str, Tensor]:
        """Detections in the first of ``images`` (uint8 (H, W, 3) frames of one episode, frame 0
        first), after the method's adaptation: boxes (xyxy px), scores, labels."""
        out = self.predict(self.encode_frames(images))
        return self.detector.detections(out, max_detections)[0]

    @property
    def max_frames(self) -> int | None:
        """The most frames an episode may have (None: any number)."""
        return None

    @property
    def device(self) -> torch.device:
        """Where the method's weights (and so its inputs) live."""
        return self.detector.pos.device

    @torch.no_grad()
    def encode_frames(self, images: list[np.ndarray] | np.ndarray) -> TaskFrames:
        """One episode's uint8 (H, W, 3) frames through the frozen backbone + encoder, as the
        TaskFrames (1 task × F frames) the cache would give."""
        batch = episode_array(images, self.detector.image_size, self.max_frames)
        x = self.detector.preprocess(torch.from_numpy(batch).to(self.device))
        enc = self.detector.encode(x)
        return TaskFrames(enc["memory"][None], enc["ref"][None] if "ref" in enc else None, [])

    def backward(self, frames: TaskFrames, rng: np.random.Generator,
                 reduction: Reduction = alone, step: int = 0) -> dict[str, float]:
        """Compute the training loss of a batch (``frames``: this process's slice of it, see
        :class:`Reduction`) at training step ``step`` and fill ``.grad``; returns numbers to
        log, for the whole batch."""
        raise NotImplementedError(f"{self.name} is not trained")

    def param_groups(self) -> list[dict[str, Any]]:
        """Optimiser groups: θ at the detector rate (β₁)."""
        return [{"name": "detector", "lr": self.cfg.train.lr_detector,
                 "params": [p for p in self.detector.parameters() if p.requires_grad]}]

    def detection_loss(self, out: dict[str, Any], targets: list[dict[str, Tensor]],
                       total: Total = alone.total) -> Tensor:
        """L_det: the DETR set loss (with auxiliary decoder layers) of flat (N, Q, ·) outputs.
        ``total`` (a :class:`Reduction`'s): these are one slice of a batch, so the loss is
        divided by the whole batch's box count (it is the slice's share of the batch's loss)."""
        return self.criterion(out, targets, total)[0]


def episode_array(images: list[np.ndarray] | np.ndarray, size: int, max_frames: int | None
                  ) -> np.ndarray:
    """An episode's frames as one (F, size, size, 3) uint8 array, or a ValueError naming what
    the frames must be (the detector's input size is fixed by its checkpoint)."""
    want = f"frames must be uint8 RGB arrays of shape ({size}, {size}, 3)"
    if isinstance(images, np.ndarray) and images.ndim == 3:
        raise ValueError(f"got one array of shape {images.shape}; pass a list of frames "
                         f"(frame 0 first): {want}")
    frames = list(images)
    if not frames:
        raise ValueError(f"got no frames; {want}, frame 0 first")
    if max_frames is not None and len(frames) > max_frames:
        raise ValueError(f"got {len(frames)} frames; this model takes at most {max_frames} "
                         "(frame 0 and one per action)")
    for i, f in enumerate(frames):
        if not isinstance(f, np.ndarray):
            raise ValueError(f"frame {i} is a {type(f).__name__}; {want}")
        if f.dtype != np.uint8:
            raise ValueError(f"frame {i} has dtype {f.dtype}; {want} (0..255)")
        if f.shape != (size, size, 3):
            raise ValueError(f"frame {i} has shape {f.shape}; {want}: resize to {size}x{size} "
                             "px")
    return np.ascontiguousarray(np.stack(frames))


def loss_step(loss: Callable[[Params, Tensor, Tensor | None], Tensor], params: Params,
              frames: TaskFrames, lr: float) -> Params:
    """One SGD step of ``params`` on ``loss(params, memory, ref)`` for every task at once:
    the adapted parameters of each task (leading dim B). For hand-designed test-time losses."""
    params = {k: v.detach() for k, v in params.items()}
    ref_dim = 0 if frames.ref is not None else None
    with torch.enable_grad():
        grads = vmap(grad(loss), in_dims=(None, 0, ref_dim))(params, frames.memory, frames.ref)
    return sgd_step(params, {k: g.detach() for k, g in grads.items()}, lr)


def _lead(out: dict[str, Any]) -> dict[str, Any]:
    """One task's outputs with the leading task dim (of size 1) that vmap would add."""
    res: dict[str, Any] = {key: out[key][None] for key in ("logits", "boxes", "embed")}
    if "aux" in out:
        res["aux"] = [_lead(a) for a in out["aux"]]
    return res


def frame(out: dict[str, Any], k: int) -> dict[str, Any]:
    """Frame ``k`` of (B, F, ...) outputs, auxiliary layers included."""
    res: dict[str, Any] = {key: out[key][:, k] for key in ("logits", "boxes", "embed")}
    if "aux" in out:
        res["aux"] = [frame(a, k) for a in out["aux"]]
    return res


def flat(out: dict[str, Any]) -> dict[str, Any]:
    """(B, F, ...) outputs as (B·F, ...), auxiliary layers included."""
    res: dict[str, Any] = {key: out[key].flatten(0, 1) for key in ("logits", "boxes", "embed")}
    if "aux" in out:
        res["aux"] = [flat(a) for a in out["aux"]]
    return res


def task_slice(out: dict[str, Any], i: int) -> dict[str, Any]:
    """Task ``i`` of (B, Q, ·) outputs, as a batch of one (auxiliary layers included)."""
    return rows(out, i, i + 1)


def first_frame(frames: TaskFrames) -> TaskFrames:
    """Frame 0 of every task (targets too, where there are any)."""
    return frames.span(0, 1)


class SupervisorMethod(Method):
    """A method with a supervisor that moves; by default by P_rand (uniform actions)."""

    uses_supervisor = True
    moves = True
    heads: tuple[str, ...] = ()  # the supervisor's heads the method uses (supervisor.HEADS)

    def __init__(self, cfg: Config, detector: Detector, criterion: SetCriterion,
                 frames: int, train_tasks: int = 0) -> None:
        super().__init__(cfg, detector, criterion)
        self.supervisor = Supervisor(cfg.supervisor, frames, detector.cfg.d_model,
                                     detector.head.class_embed.out_features,
                                     detector.cfg.num_queries, detector.grid, self.n_actions,
                                     self.heads)

    @property
    def max_frames(self) -> int | None:
        return self.supervisor.frames

    def next_action(self, frames: TaskFrames | None, rng: np.random.Generator) -> int:
        return int(rng.integers(0, self.n_actions))

    def param_groups(self) -> list[dict[str, Any]]:
        """θ at β₁, φ at β₂ (the policy's own parameters, where learned, at β₃)."""
        t = self.cfg.train
        policy = {n for n, _ in self.supervisor.named_parameters() if is_policy(n)}
        own = [p for n, p in self.supervisor.named_parameters() if n not in policy]
        groups = [*super().param_groups(),
                  {"name": "supervisor", "lr": t.lr_supervisor, "params": own}]
        pol = [p for n, p in self.supervisor.named_parameters() if n in policy]
        if pol:
            groups.append({"name": "policy", "lr": t.lr_policy, "params": pol})
        return groups

    def image_tokens(self, frames: TaskFrames) -> Tensor:
        """Pooled encoder memory (B, F, P, d): the supervisor's image tokens."""
        return self.supervisor.pooled(frames.memory)
