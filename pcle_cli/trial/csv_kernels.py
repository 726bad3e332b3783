"""The run directory's CSV text, compiled: each float64 as CPython's ``repr`` writes it.

``trajectory.csv`` and ``frames.csv`` hold every value as its shortest round-trip decimal text
(so that ``pcle report`` recomputes the same metrics from the files) and integral values below
1e15 as integers (:func:`pcle_cli.trial.recorder.csv_text_reference`, the Python writer). CPython
finds the shortest digits with David Gay's ``dtoa``, about 0.4 us a value on the 2-core machine;
a 14-user study writes some 25 million of them (issue 15, seventeenth round). Here the digits
come from Ryu (Adams 2018), which finds the same shortest, correctly rounded digit string with
64-bit arithmetic and two tables of 128-bit powers of five, and :func:`_put_float` lays them out
as ``float.__repr__`` does (``format_float_short`` with ``'r'``: positional for decimal exponents
in [-4, 16), else ``d.ddde+XX``; ``.0`` after an integral value). ``tests/test_csv_text.py``
holds the text equal to the Python writer's over 400,000 doubles from random bit patterns and
the edge cases.

There is no library that gives ``repr``'s text faster: NumPy's ``astype(str)`` (Dragon4) is
slower than ``repr`` and JSON encoders format exponents their own way.

References
----------
.. [1] U. Adams, "Ryu: fast float-to-string conversion", PLDI 2018, pp. 270-282,
       doi:10.1145/3192366.3192369.
"""

from __future__ import annotations

import numpy as np

from pcle_cli.jit import kernel

#: Bits of the tables' powers of five (Ryu's ``DOUBLE_POW5_INV_BITCOUNT`` and ``DOUBLE_POW5_BITCOUNT``).
POW5_INV_BITCOUNT = 125
POW5_BITCOUNT = 125
_M64 = (1 << 64) - 1


def _tables() -> tuple[np.ndarray, np.ndarray]:
    """Ryu's tables, made exactly with Python integers: ``(lo, hi)`` 64-bit halves of each entry.

    ``inv[q] = floor(2**(bitlength(5**q) - 1 + 125) / 5**q) + 1`` for q < 342 and
    ``pow5[i] = 5**i`` scaled to 125 bits (shifted right, or left for small i) for i < 326.
    """
    inv = np.zeros((342, 2), dtype=np.uint64)
    for q in range(342):
        p = 5**q
        v = (1 << (p.bit_length() - 1 + POW5_INV_BITCOUNT)) // p + 1
        inv[q] = (v & _M64, v >> 64)
    pow5 = np.zeros((326, 2), dtype=np.uint64)
    for i in range(326):
        p = 5**i
        shift = p.bit_length() - POW5_BITCOUNT
        v = p >> shift if shift >= 0 else p << -shift
        pow5[i] = (v & _M64, v >> 64)
    return inv, pow5


POW5_INV_SPLIT, POW5_SPLIT = _tables()

#: Bytes one value can take: sign, 17 digits, point, ``e-308``.
MAX_VALUE_BYTES = 25

_U32 = np.uint64(0xFFFFFFFF)
_ZERO = np.uint64(0)
_ONE = np.uint64(1)
_TWO = np.uint64(2)
_FOUR = np.uint64(4)
_FIVE = np.uint64(5)
_TEN = np.uint64(10)
_HUNDRED = np.uint64(100)
_SH32 = np.uint64(32)
_SH52 = np.uint64(52)
_SH64 = np.uint64(64)
_MANT = np.uint64((1 << 52) - 1)
_EXPMASK = np.uint64(0x7FF)
_HIDDEN = np.uint64(1 << 52)


@kernel
def _umul128(a: np.uint64, b: np.uint64) -> tuple[np.uint64, np.uint64]:  # pragma: no cover - compiled
    """The 128-bit product of two 64-bit integers as ``(hi, lo)``."""
    a_lo, a_hi = a & _U32, a >> _SH32
    b_lo, b_hi = b & _U32, b >> _SH32
    b00 = a_lo * b_lo
    b01 = a_lo * b_hi
    b10 = a_hi * b_lo
    b11 = a_hi * b_hi
    mid1 = b10 + (b00 >> _SH32)
    mid2 = b01 + (mid1 & _U32)
    hi = b11 + (mid1 >> _SH32) + (mid2 >> _SH32)
    lo = ((mid2 & _U32) << _SH32) | (b00 & _U32)
    return hi, lo


@kernel
def _mul_shift64(m: np.uint64, mul_lo: np.uint64, mul_hi: np.uint64, j: int) -> np.uint64:  # pragma: no cover
    """``(m * mul) >> j`` for a 128-bit ``mul`` and ``64 <= j < 128``, to 64 bits."""
    hi0, _ = _umul128(m, mul_lo)
    hi2, lo2 = _umul128(m, mul_hi)
    s_lo = hi0 + lo2
    s_hi = hi2 + (_ONE if s_lo < hi0 else _ZERO)
    shift = np.uint64(j - 64)
    if shift == _ZERO:
        return s_lo
    return (s_hi << (_SH64 - shift)) | (s_lo >> shift)


@kernel
def _pow5_factor(v: np.uint64) -> int:  # pragma: no cover - compiled
    count = 0
    while v > _ZERO and v % _FIVE == _ZERO:
        v = v // _FIVE
        count += 1
    return count


@kernel
def _pow5bits(e: int) -> int:  # pragma: no cover - compiled
    return ((e * 1217359) >> 19) + 1


@kernel
def shortest_digits(bits: np.uint64) -> tuple[np.uint64, int]:  # pragma: no cover - compiled
    """Ryu's ``d2d``: the shortest digits ``output`` and exponent ``e`` with ``output * 10**e`` the double.

    ``bits`` is a finite, non-zero double's IEEE-754 pattern with the sign bit cleared.
    """
    mantissa = bits & _MANT
    exponent = int((bits >> _SH52) & _EXPMASK)
    if exponent == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = mantissa
    else:
        e2 = exponent - 1023 - 52 - 2
        m2 = _HIDDEN | mantissa
    accept_bounds = (m2 & _ONE) == _ZERO
    mv = _FOUR * m2
    mm_shift = _ONE if (mantissa != _ZERO or exponent <= 1) else _ZERO
    vm_trailing = False
    vr_trailing = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)
        e10 = q
        k = POW5_INV_BITCOUNT + _pow5bits(q) - 1
        i = -e2 + q + k
        lo, hi = POW5_INV_SPLIT[q, 0], POW5_INV_SPLIT[q, 1]
        vr = _mul_shift64(mv, lo, hi, i)
        vp = _mul_shift64(mv + _TWO, lo, hi, i)
        vm = _mul_shift64(mv - _ONE - mm_shift, lo, hi, i)
        if q <= 21:
            if mv % _FIVE == _ZERO:
                vr_trailing = _pow5_factor(mv) >= q
            elif accept_bounds:
                vm_trailing = _pow5_factor(mv - _ONE - mm_shift) >= q
            elif _pow5_factor(mv + _TWO) >= q:
                vp -= _ONE
    else:
        q = ((-e2 * 732923) >> 20) - (1 if -e2 > 1 else 0)
        e10 = q + e2
        i = -e2 - q
        k = _pow5bits(i) - POW5_BITCOUNT
        j = q - k
        lo, hi = POW5_SPLIT[i, 0], POW5_SPLIT[i, 1]
        vr = _mul_shift64(mv, lo, hi, j)
        vp = _mul_shift64(mv + _TWO, lo, hi, j)
        vm = _mul_shift64(mv - _ONE - mm_shift, lo, hi, j)
        if q <= 1:
            vr_trailing = True
            if accept_bounds:
                vm_trailing = mm_shift == _ONE
            else:
                vp -= _ONE
        elif q < 63:
            vr_trailing = (mv & ((_ONE << np.uint64(q)) - _ONE)) == _ZERO
    removed = 0
    last_removed = _ZERO
    if vm_trailing or vr_trailing:  # the general case (rare)
        while vp // _TEN > vm // _TEN:
            vm_trailing = vm_trailing and vm % _TEN == _ZERO
            vr_trailing = vr_trailing and last_removed == _ZERO
            last_removed = vr % _TEN
            vr, vp, vm = vr // _TEN, vp // _TEN, vm // _TEN
            removed += 1
        if vm_trailing:
            while vm % _TEN == _ZERO:
                vr_trailing = vr_trailing and last_removed == _ZERO
                last_removed = vr % _TEN
                vr, vp, vm = vr // _TEN, vp // _TEN, vm // _TEN
                removed += 1
        if vr_trailing and last_removed == _FIVE and vr % _TWO == _ZERO:
            last_removed = np.uint64(4)  # round half to even
        up = (vr == vm and (not accept_bounds or not vm_trailing)) or last_removed >= _FIVE
        output = vr + (_ONE if up else _ZERO)
    else:
        round_up = False
        if vp // _HUNDRED > vm // _HUNDRED:
            round_up = vr % _HUNDRED >= np.uint64(50)
            vr, vp, vm = vr // _HUNDRED, vp // _HUNDRED, vm // _HUNDRED
            removed += 2
        while vp // _TEN > vm // _TEN:
            round_up = vr % _TEN >= _FIVE
            vr, vp, vm = vr // _TEN, vp // _TEN, vm // _TEN
            removed += 1
        output = vr + (_ONE if (vr == vm or round_up) else _ZERO)
    return output, e10 + removed


@kernel
def _n_digits(v: np.uint64) -> int:  # pragma: no cover - compiled
    """How many decimal digits ``v`` has (one for zero)."""
    n = 1
    while v >= _TEN:
        v = v // _TEN
        n += 1
    return n


@kernel
def _put_digits(out: np.ndarray, pos: int, v: np.uint64, n: int) -> None:  # pragma: no cover - compiled
    """Write the ``n`` decimal digits of ``v`` at ``out[pos:pos + n]``."""
    for t in range(n - 1, -1, -1):
        out[pos + t] = np.uint8(48 + int(v % _TEN))
        v = v // _TEN


@kernel
def _put_float(out: np.ndarray, pos: int, x: float, bits: np.uint64) -> int:  # pragma: no cover - compiled
    """Write ``repr(x)`` at ``out[pos:]`` (``bits``: ``x``'s IEEE-754 pattern); return the position after it."""
    if x != x:
        out[pos], out[pos + 1], out[pos + 2] = 110, 97, 110  # nan
        return pos + 3
    if bits >> np.uint64(63) != _ZERO:
        out[pos] = 45  # "-"
        pos += 1
        bits = bits & np.uint64(0x7FFFFFFFFFFFFFFF)
    if (bits >> _SH52) == _EXPMASK:
        out[pos], out[pos + 1], out[pos + 2] = 105, 110, 102  # inf
        return pos + 3
    if bits == _ZERO:
        out[pos], out[pos + 1], out[pos + 2] = 48, 46, 48  # 0.0
        return pos + 3
    digits, e = shortest_digits(bits)
    n = _n_digits(digits)
    decpt = e + n  # the value is 0.d1d2...dn x 10**decpt
    if decpt <= -4 or decpt > 16:  # d.ddd e+XX
        _put_digits(out, pos + 1, digits, n)
        out[pos] = out[pos + 1]
        if n > 1:
            out[pos + 1] = 46  # "."
            pos += n + 1
        else:
            pos += 1
        exp10 = decpt - 1
        out[pos] = 101  # "e"
        out[pos + 1] = 45 if exp10 < 0 else 43
        a = -exp10 if exp10 < 0 else exp10
        nd = 3 if a >= 100 else 2
        _put_digits(out, pos + 2, np.uint64(a), nd)
        return pos + 2 + nd
    if decpt <= 0:  # 0.000ddd
        out[pos], out[pos + 1] = 48, 46
        pos += 2
        for _ in range(-decpt):
            out[pos] = 48
            pos += 1
        _put_digits(out, pos, digits, n)
        return pos + n
    if decpt >= n:  # ddd000.0
        _put_digits(out, pos, digits, n)
        pos += n
        for _ in range(decpt - n):
            out[pos] = 48
            pos += 1
        out[pos], out[pos + 1] = 46, 48
        return pos + 2
    _put_digits(out, pos + 1, digits, n)  # dd.ddd: the first decpt digits move left one place
    for t in range(decpt):
        out[pos + t] = out[pos + 1 + t]
    out[pos + decpt] = 46
    return pos + n + 1


@kernel
def _put_int(out: np.ndarray, pos: int, x: float) -> int:  # pragma: no cover - compiled
    """Write ``str(int(x))`` of an integral ``|x| < 1e15`` at ``out[pos:]``."""
    v = int(x)
    if v < 0:
        out[pos] = 45
        pos += 1
        v = -v
    u = np.uint64(v)
    n = _n_digits(u)
    _put_digits(out, pos, u, n)
    return pos + n


@kernel
def csv_body(rows: np.ndarray, bits: np.ndarray, out: np.ndarray) -> int:  # pragma: no cover - compiled
    """The CSV lines of ``rows`` (float64, C order) into ``out`` (uint8); return the bytes written.

    ``bits`` is ``rows.view(np.uint64)``.

    Each value as :func:`pcle_cli.trial.recorder.csv_text_reference` writes it: an integral
    finite value below 1e15 in magnitude as an integer (``-0.0`` as ``0``), any other as
    ``repr``; values joined by ``,``, each row ended by a newline. ``out`` needs
    ``rows.size * MAX_VALUE_BYTES + rows.shape[0]`` bytes.
    """
    n, k = rows.shape
    pos = 0
    for r in range(n):
        for c in range(k):
            x = rows[r, c]
            if c > 0:
                out[pos] = 44
                pos += 1
            if x - x == 0.0 and x == np.floor(x) and abs(x) < 1e15:
                pos = _put_int(out, pos, x)
            else:
                pos = _put_float(out, pos, x, bits[r, c])
        out[pos] = 10
        pos += 1
    return pos


def csv_text(columns: tuple[str, ...], rows: np.ndarray) -> str:
    """The CSV text of float ``rows`` under the header ``columns`` (compiled; see the module docstring)."""
    rows = np.ascontiguousarray(np.asarray(rows, dtype=np.float64).reshape(-1, len(columns)))
    head = ",".join(columns) + "\n"
    if rows.size == 0:
        return head
    buf = np.empty(rows.size * MAX_VALUE_BYTES + rows.shape[0], dtype=np.uint8)
    end = csv_body(rows, rows.view(np.uint64), buf)
    return head + buf[:end].tobytes().decode("ascii")
