"""`interactron verify`: every file of a store, a run directory or a feature cache checked
against the SHA-256 interactron recorded when it wrote it, without using any of it."""

from __future__ import annotations

from pathlib import Path

from interactron.data.store import StoreError


def verify(path: str | Path) -> str:
    """One line saying what ``path`` holds and that it is whole; the first damaged or missing
    file raises the error that names it and the fix."""
    from interactron.checkpoint import read_checkpoint, read_state
    from interactron.data.features import FeatureCache
    from interactron.data.store import Store
    from interactron.integrity import read_json
    from interactron.runlog import read_log

    d = Path(path)
    if any((d / name).is_file() for name in ("manifest.json", "progress.json", "shard.json")):
        store = Store(d)
        listed = [*store.manifest["checksums"], *store.manifest.get("coco_checksums", {})]
        for rel in listed:
            store.verify(rel)
        old = "" if "sha256" in read_json(d / "manifest.json", "") else (
            " (a manifest written before it was sealed itself)")
        return f"store {d}: {len(listed)} files match its manifest{old}"
    if (d / "model.safetensors").is_file() or ((d / "meta.json").is_file()
                                               and not (d / "memory.npy").is_file()):
        meta = read_checkpoint(d)[2]
        checked = ["model.safetensors", "meta.json", "config.yaml"]
        if "config_sha256" not in meta:
            checked[-1] += " (written before checksums: read, not verified)"
        if (d / "state.pt").is_file():
            read_state(d / "state.pt")
            checked.append("state.pt")
        if (d / "test_metrics.json").is_file():
            read_json(d / "test_metrics.json", "delete it and rerun the run's training command")
            checked.append("test_metrics.json")
        if (d / "log.jsonl").is_file():
            read_log(d / "log.jsonl")
            checked.append("log.jsonl")
        caches = [FeatureCache(m.parent) for m in sorted(d.glob("features/*/*/meta.json"))]
        old = sum("files" not in c.meta for c in caches)
        return (f"run {d}: {', '.join(checked)} whole" +
                (f"; {len(caches)} feature caches whole" if caches else "") +
                (f" ({old} made before checksums: read, not verified)" if old else ""))
    if (d / "meta.json").is_file():
        cache = FeatureCache(d)
        if "files" not in cache.meta:
            return f"feature cache {d}: readable (made before checksums: not verified)"
        return f"feature cache {d}: {len(cache.meta['files'])} files whole"
    raise StoreError(f"{d} holds no store, run or feature cache; pass the directory of one")
