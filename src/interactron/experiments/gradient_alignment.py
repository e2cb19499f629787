"""Gradient alignment: does a learned loss's step point where frame 0's true gradient points?

    python -m interactron.experiments gradient_alignment --run RUN [RUN ...]
        [--store data/cpu_val] [--split test] [--tasks 200]
    python -m interactron.experiments gradient_alignment --run RUN [RUN ...] --decompose
        [--store S]
    python -m interactron.experiments gradient_alignment --curve COS:RATIO [...] [--store S]
        [--alpha A]
    python -m interactron.experiments gradient_alignment --parts [--run RUN ...] [--store S]
        [--alpha A]

For each task (its trajectory drawn as the evaluator draws it), the cosine between the
learned loss's θ-gradient ∇θ L_ada^φ(θ, F) and the true frame-0 gradient ∇θ L_det(θ, f₀)
(which reads the labels), over every adapted θ tensor, and the same for the class head
alone (``--curve 1:1 --only class_embed``: the oracle step there alone is worth nearly all
of its gain), and the frame-0 detection
loss that the learned step gains, beside what one step along the true gradient at the same α
gains. Printed per run: each mean over tasks with its bootstrap 95 % interval. ``--split
train`` scores the run's own training tasks (how well it fits), the default test split of
``--store`` unseen scenes (how well that carries over). A cosine of 1 is the oracle's
direction; 0, a step orthogonal to it.

``--decompose`` splits each run's learned step into its component along the true gradient
and the rest, and scores each alone (AP50 on frame 0, as the evaluator scores it).
``--curve`` steps the frozen detector along made gradients of a given cosine with the true one
and norm ratio to it, their error a random orthogonal direction: what that alignment would be
worth if the error were unstructured. ``--decompose --only PREFIX`` adds the learned step on
those θ tensors alone and on the rest; ``--decompose --common N``, its part along its own mean
over N training tasks and the rest. ``--parts`` splits frame 0's loss into the class term of
the queries matched to a box, that of the others and the box terms, steps the frozen detector
along each part's true gradient alone, and gives each run's cosine with each part. All read
frame 0's labels: they are diagnostics. Every figure printed is also a row of the result
(``--out``; the mean over tasks of a cosine or a loss gain with its bootstrap interval, or an
AP50 gain in points with its paired-bootstrap interval).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from interactron.checkpoint import detector_of
from interactron.data.features import build_cache
from interactron.data.store import Store
from interactron.evaluation import open_checkpoint, trajectory_rng
from interactron.experiments.ceilings import true_gradients
from interactron.experiments.flags import out_path, parser, setup
from interactron.experiments.gradients import (
    PARTS,
    gradient_cosine,
    project_out,
    score_shift_gradients,
    top_scores,
)
from interactron.experiments.results import Result, gain_rows, new_result, row, write_result
from interactron.experiments.scoring import Scorer
from interactron.methods import load_method
from interactron.methods.base import first_frame, frame, task_slice
from interactron.options.inner import sgd_step
from interactron.stats import interval_text

DEFAULT_STORE = "data/cpu_val"  # --curve, --parts and --decompose score here unless told


def cosines(model, cache, tasks: list[int], seed: int, batch: int = 16
            ) -> tuple[np.ndarray, ...]:
    """Per task: cos(∇θ L_ada, ∇θ L_det(f₀)) over all of θ and over the class head only, and
    the frame-0 loss gained by the learned step and by the true-gradient step at the same α."""
    every, head, gain, oracle = [], [], [], []
    theta = {k: v.detach() for k, v in model.theta().items()}
    cls = [k for k in theta if "class" in k]
    for start in range(0, len(tasks), batch):
        ids = tasks[start:start + batch]
        with torch.no_grad():
            states = [model.rollout(cache, t, trajectory_rng(seed, t)) for t in ids]
        frames = cache.gather(ids, states)
        g_ada = model.inner_gradients(theta, frames, create_graph=False)
        g_det = model.detection_gradients(frames)
        every.append(gradient_cosine(g_ada, g_det).detach())
        b, alpha = len(ids), model.cfg.adapt.alpha
        with torch.no_grad():
            base = model.frame0_losses({k: v.expand(b, *v.shape) for k, v in theta.items()},
                                       frames)
            gain.append(base - model.frame0_losses(sgd_step(theta, g_ada, alpha), frames))
            oracle.append(base - model.frame0_losses(sgd_step(theta, g_det, alpha), frames))
        head.append(gradient_cosine({k: g_ada[k] for k in cls},
                                    {k: g_det[k] for k in cls}).detach())
    return tuple(torch.cat(x).numpy() for x in (every, head, gain, oracle))


def blended_theta(method, alpha: float, cos: float, ratio: float, only: str = "",
                  seed: int = 0):
    """θ after one step of size ``alpha`` along a made gradient of each task: ``ratio`` × the
    true frame-0 gradient's norm, at cosine ``cos`` with it, the rest a random direction
    orthogonal to it (seeded by the task). What a learned loss of that alignment could give
    if its error were unstructured. ``only``: the step moves the θ tensors of that name prefix
    alone (the gradient made from theirs)."""
    theta = {k: v.detach() for k, v in method.theta().items()}
    moved = [k for k in theta if k.startswith(only)]

    def stepped(frames):
        b = len(frames.targets)
        p = {k: v.expand(b, *v.shape) for k, v in theta.items()}
        true = true_gradients(method, p, frames)
        t = torch.cat([true[k].flatten(1) for k in moved], 1)
        gen = torch.Generator().manual_seed(seed)
        n = torch.randn(t.shape, generator=gen, dtype=t.dtype)
        unit = t / t.norm(dim=1, keepdim=True).clamp_min(1e-12)
        n = n - (n * unit).sum(1, keepdim=True) * unit
        n = n / n.norm(dim=1, keepdim=True).clamp_min(1e-12)
        made = ratio * t.norm(dim=1, keepdim=True) * (cos * unit + (1 - cos ** 2) ** 0.5 * n)
        out, start = dict(p), 0
        for k in moved:
            v, size = p[k], p[k][0].numel()
            out[k] = v - alpha * made[:, start:start + size].reshape(v.shape)
            start += size
        return out, True

    return stepped


def cosine_curve(detector: str, store: Store, alpha: float, points: list[tuple[float, float]],
                 result: Result, only: str = "") -> None:
    """``--curve``: the frozen detector's AP50 gain after a step along made gradients of each
    (cosine, norm ratio), with the paired-bootstrap 95 % interval over tasks."""
    method, store, cache = open_checkpoint(detector, store, other_scenes=True)
    theta = {k: v.detach() for k, v in method.theta().items()}
    scorer = Scorer(store)
    base = scorer.theta(method, cache, lambda f: (theta, False))
    print(f"{store.root.name}: frozen detector AP50 {base['AP50']:.3f}; one step of α {alpha}"
          + (f" of the θ tensors {only}*" if only else ""))
    for cos, ratio in points:
        r = scorer.theta(method, cache, blended_theta(method, alpha, cos, ratio, only))
        gain = scorer.gain(scorer.matches(r["results"]), scorer.matches(base["results"]))
        result.rows.extend(gain_rows(f"cosine {cos:g}, norm ratio {ratio:g}"
                                     + (f", {only}* alone" if only else ""), store.root.name,
                                     {"AP50": gain["AP50"]}, alpha=alpha))
        print(f"  cosine {cos:.2f}, norm ratio {ratio:.2f}: AP50 {r['AP50']:.3f}, gain "
              f"{interval_text(gain['AP50'])}")


def part_gradients(model, theta: dict, frames) -> dict[str, dict]:
    """Per part of frame 0's loss (the class term of the queries matched to a box, of the
    others, and the box terms; they add up to L_det): ∇θ of that part of each task's (B, ...).
    Besides, ``scores_up``: ∇θ of minus the sum of every query's top class score, over the
    decoder layers, a direction that reads no label (a step along it raises every score)."""
    b = len(frames.targets)
    p = {k: v.detach().expand(b, *v.shape).clone().requires_grad_() for k, v in theta.items()}
    with torch.enable_grad():
        out = frame(model.decode(p, first_frame(frames), per_task=True), 0)
        losses = [model.criterion.weighted_terms(task_slice(out, i), [t[0]])
                  for i, t in enumerate(frames.targets)]
        up = -top_scores(out)
        grads = {}
        for name in (*PARTS, "scores_up"):
            total = up if name == "scores_up" else sum(x[name] for x in losses)
            g = torch.autograd.grad(total, list(p.values()), retain_graph=True,
                                    allow_unused=True)
            grads[name] = {k: torch.zeros_like(v) if d is None else d
                           for (k, v), d in zip(p.items(), g, strict=True)}
    return grads


def parts(detector: str, runs: list[str], store: Store, alpha: float, tasks: int,
          result: Result) -> None:
    """``--parts``: which part of frame 0's loss holds the AP50 headroom (the frozen detector
    stepped along each part's true gradient alone), and which part each run's learned step
    follows (its cosine with each part's gradient, at the run's own θ)."""
    method, store, cache = open_checkpoint(detector, store, other_scenes=True)
    theta = {k: v.detach() for k, v in method.theta().items()}
    scorer = Scorer(store)
    base = scorer.theta(method, cache, lambda f: (theta, False))
    print(f"{store.root.name}: frozen detector AP50 {base['AP50']:.3f}; one step of α {alpha} "
          "along the true gradient of one part of frame 0's loss:")
    # and ±scores_up scaled to each task's true-gradient norm: what a shift of every score,
    # which reads no label, does to AP50 at the size of the oracle's step
    rows = (*PARTS, "all", "+scores_up", "-scores_up")

    def stepped(frames):
        g = part_gradients(method, theta, frames)
        g["all"] = {k: sum(g[n][k] for n in PARTS) for k in theta}
        norm = lambda x: sum(x[k].pow(2).flatten(1).sum(1) for k in x).sqrt()  # noqa: E731
        scale = norm(g["all"]) / norm(g["scores_up"]).clamp_min(1e-12)
        d = g.pop("scores_up")
        up = {k: scale.view(-1, *[1] * (d[k].dim() - 1)) * d[k] for k in d}
        g["+scores_up"], g["-scores_up"] = up, {k: -v for k, v in up.items()}
        b = len(frames.targets)
        return {name: ({k: v.expand(b, *v.shape) - alpha * g[name][k]
                        for k, v in theta.items()}, True) for name in rows}

    scored = scorer.thetas(method, cache, stepped)
    for name in rows:
        r = scored[name]
        gain = scorer.gain(scorer.matches(r["results"]), scorer.matches(base["results"]))
        result.rows.extend(gain_rows(f"a step along {name}", store.root.name,
                                     {"AP50": gain["AP50"]}, alpha=alpha))
        print(f"  {name:16s} AP50 {r['AP50']:.3f}, gain {interval_text(gain['AP50'])}",
              flush=True)
    for run in runs:
        model = load_method(run)
        model.eval()
        rcache = build_cache(model.detector, detector_of(run), store, "test",
                             model.cfg.train.feature_dtype, progress=False)
        theta = {k: v.detach() for k, v in model.theta().items()}
        cos: dict[str, list] = {n: [] for n in (*PARTS, "all", "scores_up")}
        truth: dict[str, list] = {n: [] for n in (*PARTS, "all")}  # each part's with scores_up
        ids = list(range(min(tasks or rcache.num_tasks, rcache.num_tasks)))
        for start in range(0, len(ids), 16):
            chunk = ids[start:start + 16]
            with torch.no_grad():
                states = [model.rollout(rcache, t, trajectory_rng(model.cfg.seed, t))
                          for t in chunk]
            frames = rcache.gather(chunk, states)
            g_ada = model.inner_gradients(theta, frames, create_graph=False)
            g = part_gradients(model, theta, frames)
            g["all"] = {k: sum(g[n][k] for n in PARTS) for k in theta}
            for name in cos:
                cos[name].append(gradient_cosine(g_ada, g[name]).detach())
            for name in truth:
                truth[name].append(gradient_cosine(g[name], g["scores_up"]).detach())
        for what, table in (("the learned gradient", cos), ("scores_up", truth)):
            for n, v in table.items():
                result.rows.append(mean_row(f"{Path(run).name}: cosine of {what} with {n}",
                                            store.root.name, torch.cat(v).numpy()))
        print(f"{Path(run).name:28s} {store.root.name} ({len(ids)} tasks): cosine of the "
              "learned gradient with " + ", ".join(
                  f"{n}: {interval(torch.cat(v).numpy())}" for n, v in cos.items())
              + "; cosine of each true part with scores_up: " + ", ".join(
                  f"{n}: {interval(torch.cat(v).numpy())}" for n, v in truth.items()),
              flush=True)


def mean_learned_gradient(model, run: str, tasks: int, batch: int = 16) -> dict:
    """The learned loss's θ-gradient averaged over the first ``tasks`` of the run's own
    training tasks (trajectories drawn as the evaluator draws them): its task-independent
    part, which reads no label."""
    store = Store(model.cfg.store)
    cache = build_cache(model.detector, detector_of(run), store, "train",
                        model.cfg.train.feature_dtype, progress=False)
    theta = {k: v.detach() for k, v in model.theta().items()}
    total, ids = None, list(range(min(tasks, cache.num_tasks)))
    for start in range(0, len(ids), batch):
        chunk = ids[start:start + batch]
        with torch.no_grad():
            states = [model.rollout(cache, t, trajectory_rng(model.cfg.seed, t)) for t in chunk]
        g = model.inner_gradients(theta, cache.gather(chunk, states), create_graph=False)
        s = {k: v.sum(0) for k, v in g.items()}
        total = s if total is None else {k: total[k] + s[k] for k in s}
    return {k: v / len(ids) for k, v in total.items()}


def decompose(run: str, store: Store, detector: str, result: Result, only: str = "",
              common: int = 0, shift: bool = False) -> None:
    """``--decompose``: the run's AP50 gain over the frozen detector after its learned step,
    after that step's component along each task's true frame-0 gradient alone, and after the
    rest alone (each with its paired-bootstrap 95 % interval over tasks): whether what the
    learned step gets wrong is harmless noise or undoes what it gets right. With ``only``
    (a θ name prefix), also the learned step on those tensors alone and on all the others.
    With ``common`` = N, also its part along the mean learned gradient of N training tasks
    (what every task's step shares) and the rest (what is particular to the task). With
    ``shift``, its part along the label-free direction that raises every score and the rest."""
    model, store, cache = open_checkpoint(run, store, other_scenes=True)
    frozen, _, frozen_cache = open_checkpoint(detector, store, other_scenes=True)
    scorer = Scorer(store)
    base = scorer.method(frozen, frozen_cache, 0)
    learned, part = model.inner_gradients, {"name": "learned step"}
    mean = mean_learned_gradient(model, run, common) if common else {}

    def split(theta, frames, create_graph, per_task=False):
        g = learned(theta, frames, create_graph, per_task)
        if part["name"] == "learned step":
            return g
        if part["name"].startswith("learned step on"):  # keep one group of tensors
            inside = part["name"].endswith("alone")
            return {k: v if k.startswith(only) == inside else torch.zeros_like(v)
                    for k, v in g.items()}
        # the rest: g split into its component along a direction d of each task and the rest
        if part["name"].startswith(("score shift", "without")):
            d, first = score_shift_gradients(model, frames), "score shift"
        elif part["name"].startswith(("shared", "particular")):
            d, first = {k: mean[k].expand_as(g[k]) for k in g}, "shared"
        else:
            d, first = model.detection_gradients(frames), "along"
        rest = project_out(g, d)
        return {k: g[k] - rest[k] for k in g} if part["name"].startswith(first) else rest

    model.inner_gradients = split  # type: ignore[method-assign]
    names = ["learned step", "along the true gradient", "orthogonal to it"]
    if only:
        names += [f"learned step on {only}* alone", "learned step on the rest"]
    if common:
        names += ["shared: along the training mean", "particular: the rest"]
    if shift:
        names += ["score shift: along raising every score", "without the score shift"]
    for name in names:
        part["name"] = name
        r = scorer.method(model, cache, model.cfg.seed)
        gain = scorer.gain(scorer.matches(r["results"]), scorer.matches(base["results"]))
        result.rows.extend(gain_rows(f"{Path(run).name}: {name}", store.root.name,
                                     {"AP50": gain["AP50"]}))
        print(f"{Path(run).name:28s} {store.root.name}: {name:36s} AP50 {r['AP50']:.3f}, "
              f"gain {interval_text(gain['AP50'])}", flush=True)


def mean_interval(x: np.ndarray, n: int = 1000) -> tuple[float, float, float]:
    """Mean with its bootstrap 95 % interval over tasks."""
    rng = np.random.default_rng(0)
    means = x[rng.integers(0, len(x), (n, len(x)))].mean(1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return float(x.mean()), float(lo), float(hi)


def interval(x: np.ndarray, n: int = 1000) -> str:
    """:func:`mean_interval` as text."""
    mean, lo, hi = mean_interval(x, n)
    return f"{mean:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def mean_row(name: str, scenes: str, x: np.ndarray) -> dict:
    """A result row of a per-task figure's mean and its bootstrap interval."""
    mean, lo, hi = mean_interval(x)
    return row(name, scenes, "mean over tasks", mean, (lo, hi))


def alignment(runs: list[str], store: str | None, split: str, tasks: int, result: Result
              ) -> None:
    """The default: each run's per-task cosines and frame-0 loss gains (:func:`cosines`) on
    the ``split`` of ``store`` (None: the run's own), into ``result``'s rows (and printed)."""
    for run in runs:
        model = load_method(run)
        model.eval()
        st = Store(store or model.cfg.store)
        cache = build_cache(model.detector, detector_of(run), st, split,
                            model.cfg.train.feature_dtype, progress=False)
        ids = list(range(min(tasks or cache.num_tasks, cache.num_tasks)))
        every, head, gain, oracle = cosines(model, cache, ids, model.cfg.seed)
        where = f"{st.root.name}/{split}"
        for what, x in (("cosine, all of θ", every), ("cosine, class head", head),
                        ("frame-0 loss gained by the learned step", gain),
                        ("frame-0 loss gained by the true-gradient step", oracle)):
            result.rows.append(mean_row(f"{Path(run).name}: {what}", where, x))
        print(f"{Path(run).name:28s} {where} ({len(ids)} tasks): "
              f"cos all θ {interval(every)}, class head {interval(head)}; frame-0 loss "
              f"gained: learned step {interval(gain)}, true-gradient step "
              f"{interval(oracle)}")


def measure(runs: list[str], detector: str, store: str | None, split: str = "test",
            tasks: int = 200, curve: list[tuple[float, float]] | None = None,
            by_parts: bool = False, split_step: bool = False, alpha: float = 0.03,
            only: str = "", common: int = 0, shift: bool = False) -> Result:
    """One of the module docstring's measures: ``curve`` (cosine, norm ratio points), else
    ``by_parts`` (``--parts``), else ``split_step`` (``--decompose``), else each run's
    alignment; ``store`` None: each run's own (data/cpu_val for the other three)."""
    other = store or DEFAULT_STORE
    result = new_result("gradient_alignment", [store or "each run's own", detector, *runs])
    if curve is not None:
        cosine_curve(detector, Store(other), alpha, curve, result, only)
    elif by_parts:
        parts(detector, runs, Store(other), alpha, tasks, result)
    elif split_step:
        for run in runs:
            decompose(run, Store(other), detector, result, only, common, shift)
    else:
        alignment(runs, store, split, tasks, result)
    return result


def main(argv: list[str] | None = None) -> None:
    ap = parser("gradient_alignment", __doc__, "run", "detector", "tasks", "out", "threads",
                tasks=200)
    ap.add_argument("--curve", nargs="*", metavar="COS:RATIO", default=None,
                    help="instead: the frozen detector stepped along made gradients of these "
                         "cosines with the true one and norm ratios to it (e.g. 1:1 0.4:0.55)")
    ap.add_argument("--decompose", action="store_true",
                    help="instead: each run's AP50 gain after its learned step, after the "
                         "step's component along the true gradient, and after the rest")
    ap.add_argument("--parts", action="store_true",
                    help="instead: the AP50 of a step along each part of frame 0's true "
                         "gradient (matched queries' class term, the others', boxes), and "
                         "each run's cosine with each part")
    ap.add_argument("--alpha", type=float, default=0.03, help="--curve's step size")
    ap.add_argument("--only", default="", metavar="PREFIX",
                    help="--curve moves the θ tensors of this name prefix alone; "
                         "--decompose adds the learned step on them alone and on the rest")
    ap.add_argument("--common", type=int, default=0, metavar="N",
                    help="--decompose adds the step's part along its mean over N training "
                         "tasks and the rest")
    ap.add_argument("--shift", action="store_true",
                    help="--decompose adds the step's part along the label-free direction that "
                         "raises every score, and the rest")
    ap.add_argument("--store", default=None,
                    help="store (default: each run's own; data/cpu_val for --curve, --parts "
                         "and --decompose)")
    ap.add_argument("--split", default="test", choices=("train", "test"))
    args = setup(ap.parse_args(argv))
    if args.curve is None and not args.parts and not args.run:
        ap.error("give --run RUN ... (or --curve)")
    curve = (None if args.curve is None
             else [tuple(float(x) for x in c.split(":")) for c in args.curve])
    result = measure(args.run, args.detector, args.store, args.split, args.tasks, curve,
                     args.parts, args.decompose, args.alpha, args.only, args.common, args.shift)
    print(f"wrote {write_result(result, out_path(args, args.store or DEFAULT_STORE))}")


if __name__ == "__main__":
    main()
