"""What a folder holds (a store, a run, a checkpoint, a feature cache), and what that decides:
`interactron verify` checks every file of one against the SHA-256 interactron recorded when
it wrote it, without using any of it; :func:`check_output` keeps every command from writing
over what it reads or into a folder of another kind."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from interactron.data.store import StoreError

STORE_FILES = ("manifest.json", "progress.json", "shard.json", "units.sha256")
# what a run has and an exported copy lacks (test_metrics.json: also a run that reproduce
# copied from a shipped one, which train reports as finished)
RUN_FILES = ("state.pt", "log.jsonl", "test_metrics.json")


class OutputError(RuntimeError):
    """An output path that would write over an input or mix two kinds of thing in a folder."""


def holds(folder: str | Path) -> str | None:
    """What ``folder`` holds, by its files: a ``store`` (also one being collected, or a
    shard), a ``run`` (a training run, finished or not), a ``checkpoint`` (an exported copy:
    weights and meta without a training state, log or final metrics), a ``feature cache``;
    else None."""
    d = Path(folder)
    if not d.is_dir():
        return None
    if any((d / name).is_file() for name in STORE_FILES):
        return "store"
    weights, meta = (d / "model.safetensors").is_file(), (d / "meta.json").is_file()
    if meta and not weights and (d / "memory.npy").is_file():
        return "feature cache"
    if any((d / name).is_file() for name in RUN_FILES):
        return "run"
    return "checkpoint" if weights or meta else None


def _article(kind: str) -> str:
    return f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_output(out: str | Path, command: str, makes: str | None = None,
                 inputs: Mapping[str, str | Path | None] | None = None,
                 flag: str = "--out") -> None:
    """Refuse, in one line, an output of ``command`` that would write over what it reads or
    mix two kinds of thing in one folder. ``out`` is a folder the command fills with
    ``makes`` (what :func:`holds` names, or another name such as 'report'), or with
    ``makes`` None a file. Refused: ``out`` lies in one of ``inputs`` (option -> path), or a
    folder it lies in holds a store, run, checkpoint or feature cache (``out`` itself may
    hold ``makes``: a run resumed, a store completed). A file must be no folder, and a name
    that can be written (its hidden temporary beside it included): checked here, before any
    work."""
    from interactron import atomic

    path = Path(out).absolute()
    for option, given in (inputs or {}).items():
        if given is not None and _inside(path.resolve(), Path(given).resolve()):
            raise OutputError(f"{flag} {out} is {command}'s own input ({option} {given}), "
                              f"which it would write over; choose another {flag}")
    if makes is None and path.is_dir():
        raise OutputError(f"{flag} {out} is a folder; {command} writes one file: give the "
                          "file's name")
    folder = path if makes is not None else path.parent
    held = holds(folder)
    if held is not None and held != makes:
        what = _article(makes) if makes else "its output"
        shown = Path(out) if makes is not None else Path(out).parent
        raise OutputError(f"{flag} {out}: {shown} holds {_article(held)}; {command} would "
                          f"write {what} into it; choose another {flag}")
    for above in folder.resolve().parents:
        held = holds(above)
        if held is not None:
            raise OutputError(f"{flag} {out} lies inside {_article(held)} ({above}); "
                              f"{command} writes nothing into one; choose another {flag}")
    if makes is None:
        atomic.check_writable(path)


def verify(path: str | Path) -> str:
    """One line saying what ``path`` holds and that it is whole; the first damaged or missing
    file raises the error that names it and the fix."""
    from interactron.checkpoint import read_checkpoint, read_state
    from interactron.data.features import FeatureCache
    from interactron.data.store import Store
    from interactron.integrity import read_json
    from interactron.runlog import read_log

    d = Path(path)
    kind = holds(d)
    if kind == "store":
        store = Store(d)
        listed = [*store.manifest["checksums"], *store.manifest["coco_checksums"]]
        for rel in listed:
            store.verify(rel)
        return f"store {d}: {len(listed)} files match its manifest"
    if kind in ("run", "checkpoint"):
        read_checkpoint(d)  # weights (by their seal or meta.json's digest), meta, config
        whole = ["model.safetensors", "meta.json", "config.yaml"]
        if (d / "state.pt").is_file():
            read_state(d / "state.pt")
            whole.append("state.pt")
        if (d / "test_metrics.json").is_file():
            read_json(d / "test_metrics.json", "delete it and rerun the run's training command")
            whole.append("test_metrics.json")
        if (d / "log.jsonl").is_file():
            read_log(d / "log.jsonl")
            whole.append("log.jsonl")
        caches = [FeatureCache(m.parent) for m in sorted(d.glob("features/*/*/meta.json"))]
        return (f"run {d}: {', '.join(whole)} whole" +
                (f"; {len(caches)} feature caches whole" if caches else ""))
    if kind == "feature cache":
        cache = FeatureCache(d)
        return f"feature cache {d}: {len(cache.meta['files'])} files whole"
    raise StoreError(f"{d} holds no store, run or feature cache; pass the directory of one")
