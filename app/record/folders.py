"""Output folders: checked before anything is written, with one clear message when unusable."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from app.errors import RecordError, UserError

__all__ = ["DiskFullError", "disk_full_message", "is_disk_full", "prepare_out_dir"]


class DiskFullError(RecordError):
    """The disk filled up; what was recorded is kept."""


def is_disk_full(exc: BaseException) -> bool:
    """True for ENOSPC / EDQUOT, whether it comes as an OSError or as HDF5's RuntimeError text."""
    if isinstance(exc, DiskFullError):
        return True
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc)
    return "errno = 28" in text or "No space left on device" in text or "quota exceeded" in text


def disk_full_message(where: Path, what: str) -> str:
    """The one wording of "the disk is full" for files other than run records."""
    return f"{where}: disk full while writing {what}; nothing was changed (free some space)"


def prepare_out_dir(path: Path, flag: str = "--out") -> Path:
    """Create ``path`` (with its parents) if needed and check that files can be written in it.

    Raises
    ------
    UserError
        ``path`` is a file, lies under a file, cannot be created, or is not writable.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{flag} {p}: is a file, expected a folder")
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise UserError(f"{flag} {p}: {parent} is a file, expected a folder")
            break
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        if is_disk_full(exc):
            raise UserError(disk_full_message(p, "the folder")) from None
        raise UserError(f"{flag} {p}: cannot create the folder ({exc.strerror})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {p}: folder is not writable")
    return p
