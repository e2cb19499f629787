"""Multi-process training (torchrun): the rank layout and the few collectives training needs.

Every helper is the identity in a single process, so the training loop runs the same code with
or without torchrun. Gradients are all-reduced explicitly instead of through DDP's hooks: the
meta-step differentiates through an inner gradient step, which those hooks do not support.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import torch
import torch.distributed as dist

T = TypeVar("T")


class DeviceError(RuntimeError):
    """The device asked for is not there."""


@dataclass(frozen=True)
class Layout:
    """This process's place among ``world`` processes (torchrun's RANK / LOCAL_RANK)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        """Rank 0: the one process that writes logs, checkpoints and metrics."""
        return self.rank == 0


def env_layout() -> Layout:
    """The layout torchrun announces in the environment (one process when it does not)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    return Layout(int(os.environ.get("RANK", "0")), world, int(os.environ.get("LOCAL_RANK", "0")))


def active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def layout() -> Layout:
    """The layout of the initialised process group (one process without one)."""
    if not (dist.is_available() and dist.is_initialized()):
        return Layout()
    return Layout(dist.get_rank(), dist.get_world_size(), env_layout().local_rank)


def device_for(kind: str, lay: Layout) -> torch.device:
    """``cpu``, or this rank's own GPU (``cuda:LOCAL_RANK``) for ``cuda``."""
    if kind == "cuda":
        if not torch.cuda.is_available():
            raise DeviceError("--device cuda but no CUDA device is visible; use --device cpu")
        torch.cuda.set_device(lay.local_rank)
        return torch.device("cuda", lay.local_rank)
    return torch.device("cpu")


def init(kind: str = "cpu") -> bool:
    """Join torchrun's process group (gloo on the CPU, nccl on GPUs) if WORLD_SIZE > 1 and none
    is initialised yet; True when this call created it (and so must :func:`close` it)."""
    lay = env_layout()
    if lay.world <= 1 or dist.is_initialized():
        return False
    if kind == "cuda":
        torch.cuda.set_device(lay.local_rank)
    dist.init_process_group("nccl" if kind == "cuda" else "gloo", rank=lay.rank,
                            world_size=lay.world)
    return True


def close(created: bool) -> None:
    """Destroy the process group if :func:`init` created it."""
    if created and dist.is_initialized():
        dist.destroy_process_group()


def local_slice(items: Sequence[T], lay: Layout) -> list[T]:
    """This rank's contiguous part of a global batch (sizes differ by at most one)."""
    n = len(items)
    return list(items[lay.rank * n // lay.world: (lay.rank + 1) * n // lay.world])


def _device() -> torch.device:
    return torch.device("cuda", torch.cuda.current_device()) if (
        dist.get_backend() == "nccl") else torch.device("cpu")


def global_sum(values: Sequence[float]) -> list[float]:
    """Each of ``values`` summed over all ranks (float64, one collective)."""
    if not active():
        return [float(v) for v in values]
    t = torch.tensor([float(v) for v in values], dtype=torch.float64, device=_device())
    dist.all_reduce(t)
    return t.tolist()


def total(value: float) -> float:
    """``value`` summed over all ranks: a loss's normaliser over the global batch."""
    return global_sum([value])[0]


def any_rank(flag: bool) -> bool:
    """True on every rank when ``flag`` is true on some rank (e.g. a time limit reached)."""
    return global_sum([float(flag)])[0] > 0


def all_gather(obj: Any) -> list[Any]:
    """``obj`` of every rank, in rank order (pickled; for small records only)."""
    if not active():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def sum_gradients(params: Sequence[torch.nn.Parameter]) -> None:
    """Replace each ``.grad`` by its sum over ranks (one flat all-reduce).

    A parameter whose gradient is None on every rank keeps None (Adam then leaves it alone);
    where some rank has one, the others contribute zeros.
    """
    if not active():
        return
    params = [p for p in params if p.requires_grad]
    present = global_sum([float(p.grad is not None) for p in params])
    used = [p for p, n in zip(params, present, strict=True) if n > 0]
    if not used:
        return
    flat = torch.cat([(p.grad if p.grad is not None else torch.zeros_like(p)).reshape(-1)
                      for p in used])
    dist.all_reduce(flat)
    offset = 0
    for p in used:
        p.grad = flat[offset: offset + p.numel()].view_as(p).clone()
        offset += p.numel()


def barrier() -> None:
    if active():
        dist.barrier()


@contextlib.contextmanager
def main_first() -> Iterator[None]:
    """Rank 0 runs the body first (e.g. builds a shared cache), then the others."""
    lay = layout()
    if not lay.main:
        barrier()
    try:
        yield
    finally:
        if lay.main:
            barrier()
