"""Names that become parts of file paths: participant ids and record file names.

A leaf module (it imports only :mod:`app.errors`), so that configuration, session and
command line check names the same way. Why so strict: a participant id goes into the
record's file name, and a record name read from ``session.json`` is opened, recovered or
deleted; a ``/``, ``..``, a newline or an undecodable byte there would act outside the
folder or break the file listing.
"""

from __future__ import annotations

import re

from app.errors import ConfigError

__all__ = [
    "PARTICIPANT_ID_PATTERN",
    "RECORD_NAME_PATTERN",
    "check_participant_id",
    "check_record_name",
    "is_participant_id",
    "is_record_name",
]

#: participant ids: letters, digits, ``_`` and ``-``, 1 to 64 characters (ASCII only)
PARTICIPANT_ID_PATTERN = r"[A-Za-z0-9_-]{1,64}"
#: a record file name inside a session folder: no folder part, no leading dot
RECORD_NAME_PATTERN = r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,254}"

_PARTICIPANT = re.compile(PARTICIPANT_ID_PATTERN)
_RECORD = re.compile(RECORD_NAME_PATTERN)


def is_participant_id(value: object) -> bool:
    """Whether ``value`` is a valid participant id (see :data:`PARTICIPANT_ID_PATTERN`)."""
    return isinstance(value, str) and _PARTICIPANT.fullmatch(value) is not None


def check_participant_id(value: str, source: str = "--participant", key: str = "") -> str:
    """Return ``value`` if it is a valid participant id.

    Raises
    ------
    ConfigError
        Naming ``source`` (a flag or a file) and the allowed characters.
    """
    if is_participant_id(value):
        return value
    shown = value if len(value) <= 40 else f"{value[:40]}... ({len(value)} characters)"
    raise ConfigError(
        source,
        key,
        f"participant id {shown!r}: expected 1 to 64 letters, digits, '_' or '-' "
        f"({PARTICIPANT_ID_PATTERN})",
    )


def is_record_name(value: object, suffix: str = ".h5") -> bool:
    """Whether ``value`` is a plain file name (no folder, no ``..``) ending in ``suffix``."""
    return (
        isinstance(value, str)
        and _RECORD.fullmatch(value) is not None
        and value.endswith(suffix)
        and ".." not in value
    )


def check_record_name(value: object, source: str, key: str, suffix: str = ".h5") -> str:
    """Return ``value`` if it is a record file name inside its folder.

    Raises
    ------
    ConfigError
        When it names a folder part, a parent (``..``), a hidden file or another suffix.
    """
    if is_record_name(value, suffix):
        assert isinstance(value, str)
        return value
    raise ConfigError(
        source,
        key,
        f"expected the name of a {suffix} file inside this folder "
        f"(letters, digits, '_', '-', '.'; no '/' or '..'), got {value!r}",
    )
