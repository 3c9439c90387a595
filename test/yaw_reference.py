"""Exact headings of any double, for checking the node's yaw wrapping.

``true_bin(yaw, n)`` reduces the exact value of a double modulo 2 pi with pi to 400 digits
(rational arithmetic), so it is right for any finite double, 1e308 included: the reference
the wrapped bins are compared with.
"""

from __future__ import annotations

import math
from fractions import Fraction


def _pi(digits: int = 400) -> Fraction:
    """pi to about ``digits`` decimal digits (Machin's formula in integers)."""
    scale = 10 ** (digits + 10)

    def arctan_inv(x: int) -> int:
        total = term = scale // x
        x2, n, sign = x * x, 1, -1
        while term:
            term //= x2
            n += 2
            total += sign * (term // n)
            sign = -sign
        return total

    return Fraction(4 * (4 * arctan_inv(5) - arctan_inv(239)), scale)


PI = _pi()


def true_heading(yaw: float) -> Fraction:
    """The exact value of ``yaw`` wrapped into [-pi, pi), as a fraction."""
    turns = Fraction(yaw) / (2 * PI)
    return (turns - math.floor(turns + Fraction(1, 2))) * 2 * PI


def true_bin(yaw: float, n: int) -> int:
    """The bin of ``yaw`` among ``n`` bins of [-pi, pi) (bin k from -pi + k 2 pi / n)."""
    return math.floor((true_heading(yaw) + PI) / (2 * PI / n)) % n
