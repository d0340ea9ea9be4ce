"""Disk blocks reserved ahead of a bag file's writes, its size unchanged (Linux fallocate with
FALLOC_FL_KEEP_SIZE).

A write into blocks already reserved skips the filesystem's per-page delayed allocation (ext4:
its space reservation, quota and extent bookkeeping): about a third of the CPU of writing an HD
image stream to the page cache here. The size stays that of the bytes written, so a killed
recording ends where its last write ended, as without it; its reserved blocks past the end (at
most STEP) are freed when the file is cut to its size (a clean close, a failed write, reindex).
"""
from __future__ import annotations

import ctypes
import sys

STEP = 16 * 2**20  # bytes reserved at a time, past the end of the next write
_FALLOC_FL_KEEP_SIZE = 1


def _fallocate():
    """libc's fallocate, or None where there is none (not Linux)."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        function = ctypes.CDLL(None, use_errno=True).fallocate  # the symbols of the process: glibc's
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.c_int64, ctypes.c_int64]
    function.restype = ctypes.c_int
    return function


_FALLOCATE = _fallocate()


def reserve(fd: int, offset: int, length: int) -> bool:
    """Reserve the blocks of bytes [offset, offset + length) of the open file `fd`, its size
    unchanged; False when they are not (no fallocate, a filesystem without it, no space left)."""
    return _FALLOCATE is not None and _FALLOCATE(fd, _FALLOC_FL_KEEP_SIZE, offset, length) == 0
