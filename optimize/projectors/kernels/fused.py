"""What every fused pass of the matrix-free kernels shares: the per-ray work of one ray row.

A fused pass (SART's residual back projection, or the transmittance-domain gradient) gathers a
ray row ``q = P alpha`` in its projector's own way (:mod:`.separable`, :mod:`.rowwise`,
:mod:`.exact`), hands it to :func:`fused_row` — ``exp(−q)``, the error sums, the log-domain
target, the residual to spread — and spreads the result back in its own way. The vectorised
``exp`` and ``log`` behind it (:func:`exp_neg`, :func:`log_target`) and their constants live
here too.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: ``kind`` of a fused pass: SART's ``Pᵀ R (target − P alpha)`` and error sums.
SART = 0
#: ``kind`` of a fused pass: the transmittance-domain ``Pᵀ [w ⊙ (e − linear) ⊙ e]``.
TRANSMITTANCE = 1


def absent(dtype: type | np.dtype, ndim: int) -> np.ndarray:
    """A zero-size ``ndim``-D array of ``dtype``: what the fused kernels take for an optional
    array that is not there (no target, no curvature), tested by ``a.shape[0] == 0``.

    One array type for present and absent arguments keeps one compiled signature per kernel
    and dtype: ``None`` in its place would make numba compile the kernel once for every
    combination (four fused passes instead of one, most of a first run's compile time).
    """
    return np.empty((0,) * ndim, dtype=dtype)


def exp_constants(dtype: type | np.dtype) -> tuple[tuple, tuple]:
    """Constants of :func:`exp_neg` as tuples of ``dtype`` scalars: ``(reduction, taylor)``.

    ``reduction = (log2 e, ln 2 high part, ln 2 low part, clamp, exponent bias,
    2^mantissa bits, 1/2)``; ``taylor = (1/d!, …, 1/1!, 1)`` (Horner order), ``d = 7`` for
    float32 and ``d = 12`` for float64: truncation error below the dtype's rounding.
    """
    cast = np.dtype(dtype).type
    if cast is np.float32:
        reduction = (math.log2(math.e), 0.693359375, -2.12194440e-4, 87.0, 127.0, 2.0**23, 0.5)
        degree = 7
    else:
        reduction = (math.log2(math.e), 6.93147180369123816490e-01, 1.90821492927058770002e-10,
                     708.0, 1023.0, 2.0**52, 0.5)
        degree = 12
    taylor = tuple(1.0 / math.factorial(d) for d in range(degree, -1, -1))
    return tuple(cast(c) for c in reduction), tuple(cast(c) for c in taylor)


def log_constants(dtype: type | np.dtype) -> tuple[tuple, tuple]:
    """Constants of :func:`log_target` as tuples: ``(bits, series)``.

    ``bits = (mantissa bits, exponent bias, mantissa mask, bits of 1.0)`` (integers of the
    float's size); ``series`` are the coefficients, highest degree first, of a polynomial
    ``p`` with ``log(1 + t) ≈ t · p(t)`` for ``t = m − 1``, ``m ∈ [√½, √2)``: for float32
    Cephes' ``logf`` minimax polynomial (degree 11, error below float32 rounding), for float64
    the Taylor series to degree 44 (truncation ≤ 0.4143⁴⁵/45 < 1e-18). No division: the loop
    vectorises (a division per element made it 7× slower than :func:`exp_neg`).
    """
    ints: type[np.signedinteger]
    series: tuple[float, ...]
    if np.dtype(dtype).type is np.float32:
        ints = np.int32
        bits = (23, 127, (1 << 23) - 1, 0x3F800000)
        series = (7.0376836292e-2, -1.1514610310e-1, 1.1676998740e-1, -1.2420140846e-1,
                  1.4249322787e-1, -1.6668057665e-1, 2.0000714765e-1, -2.4999993993e-1,
                  3.3333331174e-1, -0.5, 1.0)
    else:
        ints = np.int64
        bits = (52, 1023, (1 << 52) - 1, 0x3FF0000000000000)
        series = tuple((-1.0) ** (k + 1) / k for k in range(44, 0, -1))
    cast = np.dtype(dtype).type
    return tuple(ints(b) for b in bits), tuple(cast(c) for c in series)


@njit(cache=True, nogil=True, fastmath=True)
def log_target(ln, inv, amax, bits_c, series, out, bits):
    """``out = min(−log ln, amax / inv)`` for a flat row: the log-domain target of rays whose
    inverse row sums are ``inv`` (a ray crossing ``r`` layers can show no less than
    ``t_min^r``; ``inv = 0``, a ray crossing none, leaves ``−log ln``, which its zero weight
    ignores). ``ln`` is clamped to the smallest normal float first, so exact zeros stay
    finite. Vectorised: exponent and mantissa come from the float's bits (``bits`` is integer
    scratch of the float's size), ``log`` of the mantissa from the polynomial ``series``
    (constants from :func:`log_constants`)."""
    mbits, bias, mask, one_bits = bits_c
    tiny = out.dtype.type(np.finfo(out.dtype).tiny)
    for m in range(ln.size):
        out[m] = max(ln[m], tiny)
    as_int = out.view(bits.dtype)
    for m in range(ln.size):  # split x = mantissa · 2^exponent through the int view alone
        b = as_int[m]
        bits[m] = (b >> mbits) - bias
        as_int[m] = (b & mask) | one_bits
    one = out.dtype.type(1)
    half = out.dtype.type(0.5)
    root2 = out.dtype.type(1.4142135623730951)
    ln2_hi = out.dtype.type(0.693359375)  # ln 2 = hi + lo, hi exact in a few bits (Cephes)
    ln2_lo = out.dtype.type(-2.121944400546905827679e-4)
    floor_w = out.dtype.type(1e-30)
    for m in range(ln.size):  # out holds the mantissa in [1, 2) now, bits the exponent
        x = out[m]
        big = x > root2
        t = (x * half if big else x) - one
        e = out.dtype.type(bits[m]) + (one if big else one - one)  # keep the float's dtype
        p = series[0]
        for d in range(1, len(series)):
            p = p * t + series[d]
        value = -((t * p + e * ln2_lo) + e * ln2_hi)
        out[m] = min(value, amax / max(inv[m], floor_w))


@njit(cache=True, nogil=True, fastmath=True)
def exp_neg(q, reduction, taylor, out, bits):
    """``out = exp(−q)`` for 1-D ``q`` (``|q|`` clamped to the ``reduction`` clamp), vectorised.

    ``−q = n ln 2 + r`` with ``|r| ≤ ln 2 / 2`` (Cody–Waite), ``exp(r)`` by the Taylor polynomial
    ``taylor``, and ``2^n`` built from its exponent bits in ``bits`` (an integer array of the
    float's size, ``int32`` for float32, ``int64`` for float64). Constants from
    :func:`exp_constants`.
    """
    log2e, ln2_hi, ln2_lo, limit, bias, scale, half = reduction
    for m in range(q.size):
        x = min(max(-q[m], -limit), limit)
        fn = np.floor(x * log2e + half)
        r = (x - fn * ln2_hi) - fn * ln2_lo
        p = taylor[0]
        for d in range(1, len(taylor)):
            p = p * r + taylor[d]
        out[m] = p
        bits[m] = (fn + bias) * scale
    two_n = bits.view(out.dtype)
    for m in range(q.size):
        out[m] *= two_n[m]


@njit(cache=True, nogil=True, fastmath=True)
def _squared_error(e, ln):
    """``Σ (e − ln)²`` over a flat row (accumulated in the row's dtype)."""
    acc = e[0] - e[0]
    for m in range(e.size):
        d = e[m] - ln[m]
        acc += d * d
    return acc


@njit(cache=True, nogil=True, fastmath=True)
def _weighted_residual(q, tg, inv):
    """Replace ``q`` by ``(tg − q) · inv``; return ``Σ (tg − q)² · inv`` (flat rows)."""
    acc = q[0] - q[0]
    for m in range(q.size):
        d = tg[m] - q[m]
        dw = d * inv[m]
        acc += d * dw
        q[m] = dw
    return acc


@njit(cache=True, nogil=True, fastmath=True)
def _transmittance_residual(e, ln, inv, weighted, out):
    """``out = w · (e − ln) · e`` with ``w = inv`` (``weighted``) or 1; returns ``Σ (e − ln)²``
    (flat rows): the ray-space factor of the transmittance gradient."""
    acc = e[0] - e[0]
    if weighted:
        for m in range(e.size):
            d = e[m] - ln[m]
            acc += d * d
            out[m] = inv[m] * d * e[m]
    else:
        for m in range(e.size):
            d = e[m] - ln[m]
            acc += d * d
            out[m] = d * e[m]
    return acc


@njit(cache=True, nogil=True, fastmath=True)
def _curvature_rows(e, inv, weighted, out):
    """``out = w · e² · r`` (flat rows), ``r`` the ray's row sum (``1/inv``, 0 where it crosses
    no layer) and ``w = 1/r`` (``weighted``: ``out = e²``) or 1. Spread by ``Pᵀ`` it gives
    the diagonal majorizer ``Pᵀ W E² P 1`` of the Gauss–Newton matrix ``Pᵀ W E² P``."""
    zero = e.dtype.type(0)
    if weighted:
        for m in range(e.size):
            out[m] = e[m] * e[m] if inv[m] > zero else zero
    else:
        for m in range(e.size):
            out[m] = e[m] * e[m] / inv[m] if inv[m] > zero else zero


def pass_constants(dtype: type | np.dtype, max_absorbance: float) -> tuple:
    """The constants of :func:`fused_row` as one tuple of ``dtype`` scalars: ``(reduction,
    taylor, log_bits, series, amax)`` (:func:`exp_constants`, :func:`log_constants`, and the
    largest absorbance of one layer)."""
    reduction, taylor = exp_constants(dtype)
    log_bits, series = log_constants(dtype)
    return reduction, taylor, log_bits, series, np.dtype(dtype).type(max_absorbance)


@njit(cache=True, nogil=True)
def row_scratch(size, like):
    """The rows :func:`fused_row` works on, each ``(size,)`` of ``like``'s dtype:
    ``(q, e, inv, tg, c)`` (``inv`` zeroed, the others uninitialised)."""
    dtype = like.dtype
    return (np.empty(size, dtype=dtype), np.empty(size, dtype=dtype), np.zeros(size, dtype=dtype),
            np.empty(size, dtype=dtype), np.empty(size, dtype=dtype))


@njit(cache=True, nogil=True)
def fused_row(kind, weighted, curvature, q, inv, linear, target, i, j, k, consts, e, tg, c, bits):
    """The per-ray work of a fused pass on ray row ``(i, j, k)``, between the gather and the
    scatter; rows are flat (``T·C``), ``q = P alpha`` and ``inv = 1/r`` (0 where ``r = 0``) on
    entry. Returns ``(Σ (e − linear)², Σ (target − q)² / r)`` with ``e = exp(−q)``.

    ``kind`` :data:`SART`: ``q`` becomes ``(target − q) / r`` (an empty ``target``,
    :func:`absent`, derives the row's target from ``linear``, :func:`log_target`, into ``tg``).
    :data:`TRANSMITTANCE`: ``q`` becomes ``w · (e − linear) · e`` with ``w = inv`` if
    ``weighted``, else 1, the second sum is 0, and with ``curvature`` ``c`` becomes ``w · e² ·
    r`` (:func:`_curvature_rows`).
    ``e`` (and ``tg``, ``c``) are scratch rows, ``bits`` integer scratch of the float's size;
    ``consts`` from :func:`pass_constants`.
    """
    reduction, taylor, log_bits, series, amax = consts
    size = q.size
    lin = linear[i, j, k].reshape(size)
    exp_neg(q, reduction, taylor, e, bits)
    if kind == SART:
        sse = _squared_error(e, lin)
        if target.shape[0] == 0:
            log_target(lin, inv, amax, log_bits, series, tg, bits)
            return sse, _weighted_residual(q, tg, inv)
        return sse, _weighted_residual(q, target[i, j, k].reshape(size), inv)
    if curvature:
        _curvature_rows(e, inv, weighted, c)
    return _transmittance_residual(e, lin, inv, weighted, q), q.dtype.type(0)
