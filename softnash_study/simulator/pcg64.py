"""numpy's default generator (PCG64) and its ziggurat normal, compiled inline: the same stream, value for value.

The sensor noise of a simulated trial is ``numpy.random.default_rng(sensor_seed).standard_normal()``,
six draws a step.  A ``Generator`` passed into a compiled loop draws through the bit generator's
function pointers (two indirect calls a draw, and one trial's draws wait on each other); here the
generator's state is four integers of an array, so the loop draws for the 16 trials of a batch in
turn, each from its own stream, with nothing in between.  ``tests/simulator/test_pcg64.py`` holds
the draws to numpy's, bit for bit, through the ziggurat's rare branches.

PCG64 (O'Neill 2014; numpy's ``pcg64.h``, ``pcg_setseq_128_xsl_rr_64``), 128-bit state ``s`` and
increment ``c``::

    s <- s M + c  (mod 2^128),   M = 2549297995355413924 * 2^64 + 4865540595714422341
    out = rotr64(hi(s) xor lo(s), hi(s) >> 58)

The normal is numpy's ziggurat (``random_standard_normal``, 256 layers; the tables are numba's copy
of numpy's ``ziggurat_constants.h``), written as numba writes it for a ``Generator``.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r

_M_HI = np.uint64(2549297995355413924)
_M_LO = np.uint64(4865540595714422341)
_MASK32 = np.uint64(0xFFFFFFFF)
_S32 = np.uint64(32)
_KI = ki_double.astype(np.uint64)
_WI = wi_double.astype(np.float64)
_FI = fi_double.astype(np.float64)


def pcg64_states(generators) -> np.ndarray:
    """``(n, 4)`` uint64 ``[hi(s), lo(s), hi(c), lo(c)]`` of numpy PCG64 generators (their current states)."""
    out = np.zeros((len(generators), 4), dtype=np.uint64)
    for j, g in enumerate(generators):
        st = g.bit_generator.state
        if st["bit_generator"] != "PCG64":
            raise ValueError(f"expected a PCG64 generator, got {st['bit_generator']}")
        s, c = int(st["state"]["state"]), int(st["state"]["inc"])
        out[j] = [s >> 64, s & (2**64 - 1), c >> 64, c & (2**64 - 1)]
    return out


@njit(cache=True, nogil=True, inline="always")
def _mulhi(a, b):
    """The high 64 bits of the 128-bit product ``a b`` of two uint64."""
    a0, a1 = a & _MASK32, a >> _S32
    b0, b1 = b & _MASK32, b >> _S32
    p00, p01, p10, p11 = a0 * b0, a0 * b1, a1 * b0, a1 * b1
    mid = (p00 >> _S32) + (p01 & _MASK32) + (p10 & _MASK32)
    return p11 + (p01 >> _S32) + (p10 >> _S32) + (mid >> _S32)


@njit(cache=True, nogil=True)
def next_uint64(st, j):
    """The next output of generator ``j`` of ``st`` (:func:`pcg64_states`), its state advanced in place."""
    hi, lo = st[j, 0], st[j, 1]
    lo_m = lo * _M_LO
    hi_m = _mulhi(lo, _M_LO) + lo * _M_HI + hi * _M_LO
    lo_n = lo_m + st[j, 3]
    hi_n = hi_m + st[j, 2] + (np.uint64(1) if lo_n < lo_m else np.uint64(0))
    st[j, 0], st[j, 1] = hi_n, lo_n
    rot = hi_n >> np.uint64(58)
    v = hi_n ^ lo_n
    return (v >> rot) | (v << ((np.uint64(64) - rot) & np.uint64(63)))


@njit(cache=True, nogil=True)
def next_double(st, j):
    """``(next >> 11) 2^-53``: numpy's ``next_double`` of PCG64, in [0, 1)."""
    return np.float64(next_uint64(st, j) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit(cache=True, nogil=True)
def standard_normal(st, j):
    """``Generator.standard_normal()`` of generator ``j`` of ``st``: numpy's ziggurat, draw for draw."""
    while True:
        r = next_uint64(st, j)
        idx = r & np.uint64(0xFF)
        r >>= np.uint64(8)
        rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
        x = np.float64(rabs) * _WI[idx]
        if r & np.uint64(1):
            x = -x
        if rabs < _KI[idx]:
            return x  # 99.3 % of the draws
        if idx == 0:  # the tail beyond r
            while True:
                xx = -ziggurat_nor_inv_r * np.log1p(-next_double(st, j))
                yy = -np.log1p(-next_double(st, j))
                if yy + yy > xx * xx:
                    return -(ziggurat_nor_r + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else ziggurat_nor_r + xx
        elif (_FI[idx - np.uint64(1)] - _FI[idx]) * next_double(st, j) + _FI[idx] < np.exp(-0.5 * x * x):
            return x
