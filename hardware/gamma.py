"""The l3d firmware's gamma curve, bit for bit (``PROTOCOL.md``, "Gamma curve").

The firmware (``firmware/l3d_core.c``, ``l3d_curve``) maps a brightness level ``L`` in
``0..M`` (``M`` = ``pwm_max``) to the PWM compare value ``round(M * (L / M) ** gamma)`` in
integer arithmetic an ATmega328P does quickly (16 x 16 -> 32 bit products only): ``log2`` by
repeated squaring, ``2 ** -t`` as a product of the constants ``2 ** -(2 ** -k)``, both with
:data:`FRAC_BITS` fractional bits.
This module does exactly the same integer operations, so the Python emulator, the host build
and the AVR binary give the same compare value for every level and gamma.

Gamma is carried in hundredths (``GAM 220`` is 2.2), :data:`GAMMA_MIN`..:data:`GAMMA_MAX`;
:data:`GAMMA_LINEAR` (1.00, the default) is the identity (duty = level), so the display's
linear-light maths sees a linear backlight unless the user asks for a curve.
"""

from __future__ import annotations

from functools import lru_cache

#: Gamma in hundredths: the identity (the default), and the accepted range.
GAMMA_LINEAR = 100
GAMMA_MIN = 100
GAMMA_MAX = 300
#: Fractional bits of the fixed-point logarithms (18: ``log2(65535) * 300`` fits 32 bits).
FRAC_BITS = 18
#: ``round(2**32 * 2 ** -(2 ** -k))`` for k = 1..FRAC_BITS (Q0.32), as in ``l3d_core.c``.
EXP2_STEPS = (
    3037000500, 3611622603, 3938502376, 4112874773, 4202935003, 4248701965,
    4271771996, 4283353945, 4289156690, 4292061010, 4293513907, 4294240540,
    4294603903, 4294785595, 4294876445, 4294921870, 4294944583, 4294955939,
)
#: Just under 1.0 in Q0.32: the start of the product in :func:`exp2_neg_fixed`.
_ONE_Q32 = 0xFFFFFFFF
_HALF_Q32 = 1 << 31


def _mul_q32(a: int, b: int) -> int:
    """``a * b >> 32`` (Q0.32) from the three products of 16-bit halves that reach bit 32
    (each truncated), as the firmware computes it with 16 x 16 -> 32 bit multiplies."""
    ah, al, bh, bl = a >> 16, a & 0xFFFF, b >> 16, b & 0xFFFF
    return ah * bh + ((ah * bl) >> 16) + ((al * bh) >> 16)


@lru_cache(maxsize=65536)
def log2_fixed(x: int) -> int:
    """``log2(x)`` with :data:`FRAC_BITS` fractional bits (about 1 unit low), for
    1 <= x < 2**16.

    Half the mantissa (in [0.5, 1), Q0.32) is squared :data:`FRAC_BITS` times; a square
    that reaches 0.5 (the mantissa's square reached 2) gives a 1 bit, else it is doubled.
    """
    if not 1 <= x <= 0xFFFF:
        raise ValueError(f"log2_fixed: x must be in 1..65535, got {x!r}")
    e = x.bit_length() - 1
    y = x << (31 - e)  # mantissa / 2, in [0.5, 1)
    r = e
    for _ in range(FRAC_BITS):
        y = _mul_q32(y, y)
        r <<= 1
        if y >= _HALF_Q32:
            r |= 1
        else:
            y <<= 1
    return r


def exp2_neg_fixed(t: int) -> int:
    """``2 ** -(t / 2**FRAC_BITS)`` in Q0.32 (just under 1.0 for t = 0), for t >= 0."""
    n = t >> FRAC_BITS
    if n >= 32:
        return 0
    r = _ONE_Q32
    for k in range(FRAC_BITS):
        if t & (1 << (FRAC_BITS - 1 - k)):
            r = _mul_q32(r, EXP2_STEPS[k])
    return r >> n


def curve(level: int, pwm_max: int, gamma: int) -> int:
    """The PWM compare value the firmware drives for brightness ``level``.

    Parameters
    ----------
    level : int
        Brightness level, 0..``pwm_max`` (larger values count as ``pwm_max``).
    pwm_max : int
        The device's PWM range, 1..65535.
    gamma : int
        Exponent in hundredths, :data:`GAMMA_MIN`..:data:`GAMMA_MAX`.

    Returns
    -------
    int
        ``round(pwm_max * (level / pwm_max) ** (gamma / 100))``, at least 1 for ``level`` > 0,
        exactly ``level`` for gamma 1.00 and ``pwm_max`` at the top; non-decreasing in
        ``level``.
    """
    if level <= 0:
        return 0
    if level >= pwm_max:
        return pwm_max
    if gamma == GAMMA_LINEAR:
        return level
    t = (log2_fixed(pwm_max) - log2_fixed(level)) * gamma // 100
    r = exp2_neg_fixed(t)  # round(r * pwm_max / 2**32), from r's 16-bit halves:
    duty = ((r >> 16) * pwm_max + (((r & 0xFFFF) * pwm_max) >> 16) + (1 << 15)) >> 16
    return max(1, duty)
