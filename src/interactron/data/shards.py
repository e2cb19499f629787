"""Sharded collection: ``collect --shard I/N`` on N machines, then one merge into a store.

Each unit is a pure function of the config and its index, so the merged store (unit files,
COCO ground truth, manifest) is the one a single collection would have written.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import Any

from interactron import atomic
from interactron.config import Config, ConfigError, build
from interactron.data.collect import (
    SHARD_RECORD,
    Shard,
    _check_progress,
    _recorded,
    damaged_files,
    finalize,
    plan_units,
)
from interactron.data.store import (
    FORMAT_VERSION,
    MANIFEST_FIX,
    StoreError,
    first_difference,
    sha256,
    unit_path,
)
from interactron.locks import exclusive


def parse_shard(text: str) -> Shard:
    """``'1/4'`` -> (1, 4); a StoreError naming the expected form otherwise."""
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise StoreError(f"--shard is '{text}'; write it as I/N, e.g. 0/2") from None
    if not 0 <= i < n:
        raise StoreError(f"--shard {text} does not exist; use I/N with 0 <= I < N")
    return i, n


def read_shard(directory: Path) -> dict[str, Any]:
    """The record of a complete shard, or a StoreError saying what to do."""
    path = directory / SHARD_RECORD
    if not path.is_file():
        if (directory / "manifest.json").is_file():
            raise StoreError(f"{directory} is a complete store, not a shard of a collection; "
                             "merge-stores joins the folders of `interactron collect --shard "
                             "I/N` (a store is used as it is)")
        if (directory / "progress.json").is_file():
            raise StoreError(f"{directory} is an unfinished shard; rerun its `interactron "
                             "collect --shard I/N` to finish it")
        raise StoreError(f"{directory} is not a collection shard (no {SHARD_RECORD}); make it "
                         f"with `interactron collect --shard I/N --out {directory}`")
    record = _recorded(path, f"collect the shard again (`interactron collect --shard I/N --out "
                             f"{directory}` after deleting {SHARD_RECORD})")
    if not isinstance(record.get("shard"), list) or not isinstance(record.get("checksums"), dict):
        raise StoreError(f"{path} is damaged (no shard or checksums entry); collect the shard "
                         "again")
    if record.get("format_version") != FORMAT_VERSION:
        raise StoreError(f"shard {directory} has format {record.get('format_version')}, this "
                         f"interactron writes {FORMAT_VERSION}; collect it again")
    return record


def merge_stores(out: str | Path, shard_dirs: list[Path]) -> dict[str, Any]:
    """Merge the complete shards of one collection into store ``out``; returns its manifest."""
    t0 = time.perf_counter()
    out = Path(out)
    if not shard_dirs:
        raise StoreError("no shard directories given; pass every `collect --shard` output")
    records = [(Path(d), read_shard(Path(d))) for d in shard_dirs]
    first_dir, first = records[0]
    n = first["shard"][1]
    for d, rec in records[1:]:
        diff = first_difference(first["identity"], rec["identity"])
        if diff:
            diff = diff.replace("in the store", f"in {first_dir}").replace("in the config",
                                                                           f"in {d}")
            raise StoreError(f"shard {d} was collected with another config than {first_dir} "
                             f"({diff}); merge only shards of one config")
        if rec["shard"][1] != n:
            raise StoreError(f"shard {d} is one of {rec['shard'][1]} shards, {first_dir} one of "
                             f"{n}; merge shards collected with the same N")
    given = sorted(rec["shard"][0] for _, rec in records)
    if len(set(given)) != len(given):
        raise StoreError(f"a shard is given twice (shards {given} of {n}); pass each once")
    missing = sorted(set(range(n)) - set(given))
    if missing:
        raise StoreError(f"shards {', '.join(f'{i}/{n}' for i in missing)} are missing; "
                         "collect them with `interactron collect --shard I/N` first")
    try:
        cfg = build(Config, first["config"], str(first_dir / SHARD_RECORD))
    except ConfigError as exc:
        raise StoreError(f"{exc}; the shard record is damaged: collect that shard again") from None
    with exclusive(out, "store"):
        _check_progress(cfg, out)
        previous = None
        if (out / "manifest.json").is_file():  # merged before: done, unless a file is damaged
            previous = (_recorded(out / "manifest.json", MANIFEST_FIX),
                        (out / "manifest.json").read_bytes())
            if not damaged_files(out, previous[0]):
                return previous[0]
            (out / "manifest.json").unlink()
        logged: dict[str, str] = {}
        for d, rec in records:
            for rel, digest in rec["checksums"].items():
                _copy_checked(d / rel, out / rel, digest)
                logged[rel] = digest
        units = plan_units(cfg)
        absent = [u for u in units if not unit_path(out, u.split, u.index).is_file()]
        if absent:
            raise StoreError(f"the shards lack {absent[0].split} unit {absent[0].index} "
                             f"({len(absent)} units in all); collect the shards again")
        return finalize(cfg, out, units, time.perf_counter() - t0, logged, previous)


def _copy_checked(src: Path, dst: Path, digest: str) -> None:
    """Copy a unit file atomically, refusing one whose checksum is not the recorded one."""
    if dst.is_file() and sha256(dst) == digest:  # a resumed merge
        return
    if not src.is_file() or sha256(src) != digest:
        raise StoreError(f"{src} is missing or damaged (checksum differs from its shard's "
                         "record); collect that shard again")
    tmp = atomic.temp_path(dst)
    shutil.copyfile(src, tmp)
    atomic.commit(tmp, dst)
