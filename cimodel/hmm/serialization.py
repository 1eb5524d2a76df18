"""Safe saving and loading of every file the project writes: tensors and primitives only.

* :func:`atomic_save` writes a payload to a temporary file in the target's folder, flushes and fsyncs it,
  then ``os.replace``-s it over the target: a save that fails half-way leaves the previous file intact.
* :func:`load_checked` reads with ``torch.load(weights_only=True)`` (no arbitrary Python object is ever
  unpickled) and checks the payload's ``format`` and ``version``. A file that is corrupt, truncated, of
  another format or of an unsupported version raises :class:`CheckpointError` (a ``ValueError``) saying so.
* Every file holds a SHA-256 ``digest`` of its payload (:func:`payload_digest`: each tensor's dtype, shape and
  bytes, each primitive's type and value), written by :func:`atomic_save` and checked by :func:`load_checked`, so a
  file changed after it was written (a flipped bit inside a tensor, which still unpickles) is refused instead of
  loaded. Files written before digests existed have none and load as before.

HMM files (``GaussianHMM.save``) and learner memory files (``ConceptLearner.save``) both go through these two
functions, so they share one error type (``MemoryFileError`` is a subclass of :class:`CheckpointError`). This
module knows no model: each file's owner builds and checks its own payload.
"""

from __future__ import annotations

import errno
import hashlib
import os
import secrets
import stat
from collections.abc import Collection
from typing import Any, BinaryIO

import torch

__all__ = ["CheckpointError", "atomic_save", "load_checked", "payload_digest", "DIGEST_KEY"]

DIGEST_KEY = "digest"
"""The payload key that holds :func:`payload_digest` of the rest of the payload."""


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt, of another format, or of an unsupported version."""


def _feed(h: Any, obj: Any) -> None:
    """Add ``obj`` to hash ``h`` unambiguously: a type tag, a length or a value, then the contents."""
    if isinstance(obj, torch.Tensor):
        t = obj.detach().to("cpu").contiguous().reshape(-1)
        h.update(f"T{str(obj.dtype)}{tuple(obj.shape)}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    elif isinstance(obj, dict):
        h.update(f"D{len(obj)}".encode())
        for k, v in obj.items():
            _feed(h, k)
            _feed(h, v)
    elif isinstance(obj, (list, tuple)):
        h.update(f"{'L' if isinstance(obj, list) else 'U'}{len(obj)}".encode())
        for v in obj:
            _feed(h, v)
    elif isinstance(obj, str):
        b = obj.encode("utf-8", "surrogatepass")
        h.update(f"S{len(b)}:".encode())
        h.update(b)
    elif isinstance(obj, bytes):
        h.update(f"B{len(obj)}:".encode())
        h.update(obj)
    elif isinstance(obj, float):
        h.update(f"F{obj.hex()};".encode())
    elif isinstance(obj, int) and not isinstance(obj, bool):
        h.update(f"I{obj:x};".encode())  # hex: no limit on the number of digits
    elif obj is None or isinstance(obj, (bool, complex)):
        h.update(f"{type(obj).__name__}{obj!r};".encode())
    else:  # other values torch.load(weights_only=True) can give back (a torch.dtype, a torch.device...)
        text = repr(obj)
        h.update(f"O{type(obj).__qualname__}{len(text)}:{text}".encode())


def payload_digest(payload: dict[str, Any]) -> str:
    """SHA-256 (hex) of a file's payload without its own ``digest`` key: the same before saving and after
    ``torch.load``, whatever device the tensors were mapped to."""
    h = hashlib.sha256()
    _feed(h, {k: v for k, v in payload.items() if k != DIGEST_KEY})
    return h.hexdigest()


def _with_digest(payload: Any) -> Any:
    """A copy of a dict payload with its :func:`payload_digest` added (other payloads unchanged)."""
    if not isinstance(payload, dict):
        return payload
    body = {k: v for k, v in payload.items() if k != DIGEST_KEY}
    return {**body, DIGEST_KEY: payload_digest(body)}


def atomic_save(payload: Any, path: str | os.PathLike | BinaryIO) -> None:
    """``torch.save(payload)`` to ``path`` atomically: temporary file in the same folder, fsync, ``os.replace``.

    If serialising or writing fails (an unsupported value, a full disk, an interrupt), the temporary file is
    removed and an existing file at ``path`` is left as it was. A missing folder or a directory at ``path`` raise
    ``FileNotFoundError`` / ``IsADirectoryError`` naming ``path``. A writable binary file object (e.g.
    ``io.BytesIO``) is written directly: its atomicity is the caller's. A dict payload is saved with its
    :func:`payload_digest` under ``"digest"`` (the caller's dict is not changed).
    """
    payload = _with_digest(payload)
    if hasattr(path, "write"):
        torch.save(payload, path)
        return
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    if os.path.isdir(path):
        raise IsADirectoryError(errno.EISDIR, "cannot save: it is a directory", path)
    try:
        fd, tmp = _create_temporary(folder, os.path.basename(path))
    except OSError as exc:  # named after the target, not the hidden temporary file
        reason = f"no folder {folder!r}" if isinstance(exc, FileNotFoundError) else exc.strerror
        raise type(exc)(exc.errno, f"cannot save: {reason}", path) from None
    try:
        try:  # a replaced file keeps its permissions
            os.chmod(tmp, stat.S_IMODE(os.stat(path).st_mode))
        except FileNotFoundError:
            pass
        with os.fdopen(fd, "wb") as fh:
            torch.save(payload, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    try:  # make the rename itself durable
        dfd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def _create_temporary(folder: str, base: str) -> tuple[int, str]:
    """A new file ``folder/.base.XXXX.partial`` opened for writing, with the mode a new file gets from the
    umask (``tempfile.mkstemp`` would give 0600)."""
    for _ in range(100):
        tmp = os.path.join(folder, f".{base}.{secrets.token_hex(4)}.partial")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no free temporary file name for {base!r} in {folder!r}")


def _name(path: Any) -> str:
    return repr(os.fspath(path)) if isinstance(path, (str, os.PathLike)) else f"<{type(path).__name__}>"


def _load_failure(exc: Exception) -> str:
    """One line saying why ``torch.load(weights_only=True)`` failed, without torch's advice to load the file
    with ``weights_only=False`` (which would run whatever code an untrusted file holds)."""
    text = str(exc)
    if "WeightsUnpickler error:" in text:  # objects other than tensors and primitives, or not a pickle at all
        detail = next((ln.strip() for ln in text.split("WeightsUnpickler error:", 1)[1].splitlines() if ln.strip()),
                      "")
        detail = detail.split(" was not an allowed global")[0].split(". ")[0]
        return f"holds objects other than tensors and primitives ({detail})" if "global" in detail.lower() else \
            f"not a tensors-and-primitives file ({detail or 'unpickling failed'})"
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    first = first.split(". ")[0]
    if not first:
        return "the file ends early (empty or truncated)" if isinstance(exc, EOFError) else "unreadable"
    return first if len(first) <= 200 else first[:200] + "..."


def _check_device(map_location: Any) -> None:
    """A device name or ``torch.device`` given as ``map_location`` names a device this machine has (callables and
    dicts are ``torch.load``'s to check)."""
    if not isinstance(map_location, (str, torch.device)):
        return
    try:
        dev = torch.device(map_location)
    except (RuntimeError, ValueError):
        raise ValueError(f"map_location {map_location!r} is not a device") from None
    backend = getattr(torch, dev.type, None) if dev.type not in ("cpu", "meta") else None
    if backend is None or not hasattr(backend, "is_available"):
        return
    if not backend.is_available():
        raise ValueError(f"map_location {map_location!r}: this machine has no {dev.type} device")
    count = getattr(backend, "device_count", None)
    if dev.index is not None and count is not None and dev.index >= count():
        raise ValueError(f"map_location {map_location!r}: this machine has {count()} {dev.type} device(s)")


def load_checked(path: str | os.PathLike | BinaryIO, *, format: str, version: int | Collection[int],
                 what: str | None = None,
                 error: type[CheckpointError] = CheckpointError, map_location: Any = "cpu") -> dict[str, Any]:
    """Read a payload written by :func:`atomic_save` and check its ``format`` and ``version`` keys.

    Args:
        path: the file.
        format: the expected ``payload["format"]``.
        version: the expected ``payload["version"]`` (or the versions this reader accepts).
        what: how the messages name the file's kind (default: ``format``).
        error: the :class:`CheckpointError` subclass to raise.
        map_location: passed to ``torch.load``.

    Raises:
        FileNotFoundError: no such file.
        ValueError: ``map_location`` names no device, or one this machine does not have.
        CheckpointError: (or ``error``) unreadable, truncated, not a dict, another format, another version, or
            contents that do not match the file's digest (changed after it was written).
    """
    what = what or format
    _check_device(map_location)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # corrupt zip, truncated file, pickle of foreign objects...
        raise error(f"{_name(path)} is not a readable {what} file ({type(exc).__name__}: "
                    f"{_load_failure(exc)})") from None
    if not isinstance(payload, dict) or payload.get("format") != format:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise error(f"{_name(path)} is not a {what} file (format {found!r}, expected {format!r})")
    accepted = (version,) if isinstance(version, int) else tuple(version)
    if payload.get("version") not in accepted:
        reads = accepted[0] if len(accepted) == 1 else ", ".join(map(str, accepted))
        raise error(f"{_name(path)}: unsupported {what} version {payload.get('version')!r} "
                    f"(this cimodel reads {reads})")
    if DIGEST_KEY in payload:  # files written before digests existed have none
        stored = payload.pop(DIGEST_KEY)
        try:
            actual = payload_digest(payload)
        except RecursionError:
            raise error(f"{_name(path)} is not a {what} file (its contents are nested too deeply)") from None
        if not isinstance(stored, str) or stored != actual:
            raise error(f"{_name(path)} is corrupt: its contents do not match the checksum it was saved with "
                        f"(the file was changed after it was written)")
    return payload
