"""The CRC-32 of MCAP files (zlib's: reflected polynomial 0xEDB88320), in one place for every
writer and checker of pbvs_ros.rosbag.

`crc32` is zlib-ng's when the optional `zlib-ng` package is importable (~4x faster than zlib's
on this project's machines: a recorder of 1920x1080 images at 30 Hz computes the CRC of 62 MB/s),
else zlib's; both give the same values, so a bag is the same file either way. `IMPLEMENTATION`
says which one runs. `crc32_combine` joins two CRCs without reading the bytes again.
"""
from __future__ import annotations

import functools
import zlib
from typing import Callable

Buffer = bytes | bytearray | memoryview

crc32_zlib: Callable[[Buffer, int], int] = zlib.crc32  # the fallback, and the reference in tests

try:
    from zlib_ng import zlib_ng as _zlib_ng
except ImportError:  # an optional speed-up (README): zlib's values are the same
    _zlib_ng = None

IMPLEMENTATION = "zlib" if _zlib_ng is None else "zlib-ng"
_crc32: Callable[[Buffer, int], int] = crc32_zlib if _zlib_ng is None else _zlib_ng.crc32


def crc32(data: Buffer, value: int = 0) -> int:
    """zlib.crc32(data, value): the CRC-32 of `data` continuing from the CRC `value` of what precedes it."""
    return _crc32(data, value)


_POLYNOMIAL = 0xEDB88320  # CRC-32 (zlib), reflected


def _multiply(a: int, b: int) -> int:
    """a * b modulo the CRC-32 polynomial (reflected bit order), as zlib's multmodp."""
    m, product = 1 << 31, 0
    while True:
        if a & m:
            product ^= b
            if a & (m - 1) == 0:
                return product
        m >>= 1
        b = (b >> 1) ^ _POLYNOMIAL if b & 1 else b >> 1


_X_POW_2N = [1 << 30]  # x^(2^n) modulo the polynomial, n = 0..31
for _ in range(31):
    _X_POW_2N.append(_multiply(_X_POW_2N[-1], _X_POW_2N[-1]))


@functools.lru_cache(maxsize=256)  # a stream's images are one size: its chunks' data lengths repeat
def _x_power(length: int) -> int:
    """x^(8 * length) modulo the polynomial: `length` zero bytes appended to a CRC."""
    power, n, k = 1 << 31, length, 3
    while n:
        if n & 1:
            power = _multiply(_X_POW_2N[k & 31], power)
        n >>= 1
        k += 1
    return power


def crc32_combine(crc1: int, crc2: int, length2: int) -> int:
    """crc32(A + B) from crc1 = crc32(A), crc2 = crc32(B) and len(B), without B (zlib's crc32_combine)."""
    return _multiply(_x_power(length2), crc1) ^ crc2
