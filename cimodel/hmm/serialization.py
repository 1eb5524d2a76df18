"""Safe saving and loading of every file the project writes: tensors and primitives only.

* :func:`atomic_save` writes a payload to a temporary file in the target's folder, flushes and fsyncs it,
  then ``os.replace``-s it over the target: a save that fails half-way leaves the previous file intact.
* :func:`load_checked` reads with ``torch.load(weights_only=True)`` (no arbitrary Python object is ever
  unpickled) and checks the payload's ``format`` and ``version``. A file that is corrupt, truncated, of
  another format or of an unsupported version raises :class:`CheckpointError` (a ``ValueError``) saying so.

HMM files (``GaussianHMM.save``) and learner memory files (``ConceptLearner.save``) both go through these two
functions, so they share one error type (``MemoryFileError`` is a subclass of :class:`CheckpointError`). This
module knows no model: each file's owner builds and checks its own payload.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Collection
from typing import Any, BinaryIO

import torch

__all__ = ["CheckpointError", "atomic_save", "load_checked"]


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, corrupt, of another format, or of an unsupported version."""


def atomic_save(payload: Any, path: str | os.PathLike | BinaryIO) -> None:
    """``torch.save(payload)`` to ``path`` atomically: temporary file in the same folder, fsync, ``os.replace``.

    If serialising or writing fails (an unsupported value, a full disk, an interrupt), the temporary file is
    removed and an existing file at ``path`` is left as it was. A writable binary file object (e.g.
    ``io.BytesIO``) is written directly: its atomicity is the caller's.
    """
    if hasattr(path, "write"):
        torch.save(payload, path)
        return
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{os.path.basename(path)}.", suffix=".partial", dir=folder)
    try:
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


def _name(path: Any) -> str:
    return repr(os.fspath(path)) if isinstance(path, (str, os.PathLike)) else f"<{type(path).__name__}>"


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
        CheckpointError: (or ``error``) unreadable, truncated, not a dict, another format, another version.
    """
    what = what or format
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # corrupt zip, truncated file, pickle of foreign objects...
        raise error(f"{_name(path)} is not a readable {what} file ({type(exc).__name__}: {exc})") from None
    if not isinstance(payload, dict) or payload.get("format") != format:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise error(f"{_name(path)} is not a {what} file (format {found!r}, expected {format!r})")
    accepted = (version,) if isinstance(version, int) else tuple(version)
    if payload.get("version") not in accepted:
        reads = accepted[0] if len(accepted) == 1 else ", ".join(map(str, accepted))
        raise error(f"{_name(path)}: unsupported {what} version {payload.get('version')!r} "
                    f"(this cimodel reads {reads})")
    return payload
