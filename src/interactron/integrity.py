"""What makes a damaged file say so: every file interactron reads back carries its SHA-256
(sealed JSON, sealed bytes) or is listed with it by a file that does (the store's manifest, a
checkpoint's meta, a feature cache's meta), so a flipped or truncated byte is named instead of
being read as if it were fine.

A file written before seals existed carries none: it is of an older layout, refused in one
line naming ``interactron migrate`` (:class:`OlderLayout`), which seals it; a file whose seal
key itself was damaged is not mistaken for one of those (:func:`read_json`).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

SEAL = "sha256"  # the key of a sealed JSON object's own digest
STATE_MAGIC = b"interactron-sealed-sha256:"  # sealed bytes: MAGIC, 64 hex digits, newline, data


class DamagedFile(RuntimeError):
    """A file whose content is not what interactron wrote; the message names it and the fix."""


class OlderLayout(DamagedFile):
    """A file of an older layout (written before seals, or lacking an entry that is current
    now); :mod:`interactron.migrate` upgrades it."""


def older_layout(where: str | Path, why: str, folder: str | Path) -> str:
    """The one line that refuses a file of an older layout: what it lacks and the command
    that upgrades ``folder``."""
    return (f"{where} is of an older layout ({why}); upgrade it with "
            f"`interactron migrate {folder}`")


def sha256(path: str | Path) -> str:
    """SHA-256 (hex) of a file, read in 1 MB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def sha256_bytes(data: bytes) -> str:
    """SHA-256 (hex) of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _digest(obj: dict[str, Any]) -> str:
    """The digest of a JSON object without its seal, independent of indentation."""
    body = {k: v for k, v in obj.items() if k != SEAL}
    return sha256_bytes(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())


def seal(obj: dict[str, Any]) -> dict[str, Any]:
    """``obj`` with its digest under :data:`SEAL`."""
    return {**{k: v for k, v in obj.items() if k != SEAL}, SEAL: _digest(obj)}


def sealed_json(obj: dict[str, Any]) -> bytes:
    """The file content of a sealed JSON object (indented, keys sorted)."""
    return json.dumps(seal(obj), indent=1, sort_keys=True).encode()


def _near_seal(key: str) -> bool:
    """Whether ``key`` could be :data:`SEAL` with a byte or two flipped."""
    return len(key) == len(SEAL) and sum(a != b for a, b in zip(key, SEAL, strict=True)) <= 2


def _checked(obj: Any, where: str, fix: str) -> tuple[dict[str, Any], bool]:
    """``obj`` without its seal and whether it had one; a non-object, a seal that does not
    hold and a garbled seal key are :class:`DamagedFile`."""
    if not isinstance(obj, dict):
        raise DamagedFile(f"{where} is damaged (not a JSON object); {fix}")
    if SEAL in obj:
        if obj[SEAL] != _digest(obj):
            raise DamagedFile(f"{where} is damaged (its content differs from its SHA-256); "
                              f"{fix}")
    elif any(_near_seal(k) for k in obj):
        raise DamagedFile(f"{where} is damaged (its SHA-256 entry is garbled); {fix}")
    return {k: v for k, v in obj.items() if k != SEAL}, SEAL in obj


def check_json(obj: Any, where: str, fix: str) -> dict[str, Any]:
    """``obj`` (parsed JSON) if it is an object whose seal holds; otherwise
    :class:`DamagedFile` naming ``where`` and ``fix``, or :class:`OlderLayout` for one
    without a seal (naming the folder of the file ``where`` names)."""
    body, sealed = _checked(obj, where, fix)
    if not sealed:
        raise OlderLayout(older_layout(where, "written before seals: no SHA-256 of its own",
                                       Path(where).parent))
    return body


def _parsed(data: bytes, where: str, fix: str) -> Any:
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        reason = "empty" if not data.strip() else f"not JSON: {str(exc).splitlines()[0]}"
        raise DamagedFile(f"{where} is damaged ({reason}); {fix}") from None


def parse_json(data: bytes, where: str, fix: str) -> dict[str, Any]:
    """A sealed JSON object from ``data``; :class:`DamagedFile` otherwise."""
    return check_json(_parsed(data, where, fix), where, fix)


def parse_json_as_written(data: bytes, where: str, fix: str) -> tuple[dict[str, Any], bool]:
    """A JSON object from ``data`` and whether it is sealed: what a migration reads (one
    sealed whose seal does not hold is damaged, never resealed)."""
    return _checked(_parsed(data, where, fix), where, fix)


def _read(path: Path, fix: str) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise DamagedFile(f"{path} is missing; {fix}") from None
    except IsADirectoryError:
        raise DamagedFile(f"{path} is a directory, not a file; {fix}") from None


def read_json(path: str | Path, fix: str) -> dict[str, Any]:
    """Read a JSON file written by :func:`sealed_json`; a missing, unreadable or damaged file
    raises :class:`DamagedFile` naming it and ``fix`` (:class:`OlderLayout` for one written
    before seals)."""
    return parse_json(_read(Path(path), fix), str(path), fix)


def read_json_as_written(path: str | Path, fix: str) -> tuple[dict[str, Any], bool]:
    """A JSON file's object and whether it is sealed (:func:`parse_json_as_written`)."""
    return parse_json_as_written(_read(Path(path), fix), str(path), fix)


def seal_bytes(data: bytes) -> bytes:
    """``data`` behind a header holding its SHA-256 (what :func:`unseal_bytes` checks)."""
    return STATE_MAGIC + sha256_bytes(data).encode() + b"\n" + data


def unseal_bytes(data: bytes, where: str, fix: str) -> bytes:
    """The data :func:`seal_bytes` sealed, checked; anything else is damaged."""
    if data.startswith(STATE_MAGIC):
        head = len(STATE_MAGIC)
        digest, body = data[head: head + 64].decode("ascii", "replace"), data[head + 65:]
        if data[head + 64: head + 65] == b"\n" and sha256_bytes(body) == digest:
            return body
        raise DamagedFile(f"{where} is damaged (its content differs from its SHA-256); {fix}")
    raise DamagedFile(f"{where} is damaged ({'empty' if not data else 'unknown header'}); {fix}")
