"""Clearing an HDF5 file's consistency flags, as ``h5clear -s`` does (pure bytes, no h5py).

A process killed while it holds an HDF5 file open for writing (without SWMR)
leaves the superblock's "file is open for write" flags set, and the HDF5
library then refuses every later open ("file is already open for write (may
use <h5clear file> to clear file consistency flags)"). The data written before
the kill is intact. h5py offers no way to clear the flags and ``h5clear`` is
not installed with it, so this module does what ``h5clear -s`` does: zero the
flags byte of a version 2/3 superblock and rewrite the superblock's Jenkins
lookup3 checksum (HDF5 file format specification, "Superblock", versions 2 and 3).
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["clear_status_flags", "lookup3", "status_flags"]

_SIGNATURE = b"\x89HDF\r\n\x1a\n"
_MASK = 0xFFFFFFFF
#: offsets HDF5 searches for the superblock (a user block shifts it by a power of two)
_SEARCH = (0, 512, 1024, 2048, 4096, 8192, 16384, 32768, 65536)


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & _MASK


def lookup3(data: bytes, initval: int = 0) -> int:
    """Bob Jenkins' lookup3 ``hashlittle``, HDF5's metadata checksum (``H5_checksum_lookup3``)."""
    length = len(data)
    a = b = c = (0xDEADBEEF + length + initval) & _MASK
    i = 0
    while length > 12:
        a = (a + int.from_bytes(data[i : i + 4], "little")) & _MASK
        b = (b + int.from_bytes(data[i + 4 : i + 8], "little")) & _MASK
        c = (c + int.from_bytes(data[i + 8 : i + 12], "little")) & _MASK
        a = (a - c) & _MASK
        a ^= _rot(c, 4)
        c = (c + b) & _MASK
        b = (b - a) & _MASK
        b ^= _rot(a, 6)
        a = (a + c) & _MASK
        c = (c - b) & _MASK
        c ^= _rot(b, 8)
        b = (b + a) & _MASK
        a = (a - c) & _MASK
        a ^= _rot(c, 16)
        c = (c + b) & _MASK
        b = (b - a) & _MASK
        b ^= _rot(a, 19)
        a = (a + c) & _MASK
        c = (c - b) & _MASK
        c ^= _rot(b, 4)
        b = (b + a) & _MASK
        length -= 12
        i += 12
    if length == 0:
        return c
    tail = data[i:] + b"\0" * (12 - length)
    a = (a + int.from_bytes(tail[0:4], "little")) & _MASK
    b = (b + int.from_bytes(tail[4:8], "little")) & _MASK
    c = (c + int.from_bytes(tail[8:12], "little")) & _MASK
    c ^= b
    c = (c - _rot(b, 14)) & _MASK
    a ^= c
    a = (a - _rot(c, 11)) & _MASK
    b ^= a
    b = (b - _rot(a, 25)) & _MASK
    c ^= b
    c = (c - _rot(b, 16)) & _MASK
    a ^= c
    a = (a - _rot(c, 4)) & _MASK
    b ^= a
    b = (b - _rot(a, 14)) & _MASK
    c ^= b
    c = (c - _rot(b, 24)) & _MASK
    return c


def _find(head: bytes) -> int:
    for off in _SEARCH:
        if head[off : off + 8] == _SIGNATURE:
            return off
    raise ValueError("no HDF5 superblock signature found")


def _layout(path: Path) -> tuple[int, int, bytearray]:
    """(superblock offset, covered length, the superblock's bytes incl. checksum)."""
    with open(path, "rb") as f:
        head = f.read(_SEARCH[-1] + 64)
    off = _find(head)
    version = head[off + 8]
    if version not in (2, 3):
        raise ValueError(f"superblock version {version} has no consistency flags to clear")
    size_of_offsets = head[off + 9]
    covered = 12 + 4 * size_of_offsets  # signature .. root object header address
    block = bytearray(head[off : off + covered + 4])
    if len(block) != covered + 4:
        raise ValueError("file too short for its superblock")
    return off, covered, block


def status_flags(path: str | os.PathLike[str]) -> int:
    """The file consistency flags byte of a v2/v3 superblock (0: closed cleanly)."""
    _off, _covered, block = _layout(Path(path))
    return block[11]


def clear_status_flags(path: str | os.PathLike[str]) -> bool:
    """Zero the consistency flags and fix the checksum in place; False if already clear.

    Raises
    ------
    ValueError
        Not an HDF5 file with a version 2/3 superblock, or its checksum is wrong
        (then more than the flags is damaged and the file is left alone).
    """
    p = Path(path)
    off, covered, block = _layout(p)
    stored = int.from_bytes(block[covered : covered + 4], "little")
    if lookup3(bytes(block[:covered])) != stored:
        raise ValueError("superblock checksum does not match; not touching the file")
    if block[11] == 0:
        return False
    block[11] = 0
    block[covered : covered + 4] = lookup3(bytes(block[:covered])).to_bytes(4, "little")
    fd = os.open(p, os.O_WRONLY)
    try:
        os.pwrite(fd, bytes(block), off)
        os.fsync(fd)
    finally:
        os.close(fd)
    return True
