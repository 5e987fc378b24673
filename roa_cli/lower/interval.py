"""Interval evaluation of an expression tree (roa_cli.expr.nodes) over boxes, vectorised.

A box is one interval per variable, given as arrays ``lo``, ``hi`` of a common shape (B,), so
B boxes are evaluated at once. The result encloses the expression's range over each box:
every operation widens its result outward by a few units in the last place (``_out``), which
covers the rounding of numpy's arithmetic and of libm's functions (within 1-2 ulp). Parameters
and constants are points (``values``). Where a box leaves a function's domain (log of a
non-positive number, division by an interval containing 0, overflow to a NaN) the enclosure
of that box is the whole line (-inf, inf): no bound, never a wrong one. A tree that uses a non-smooth or non-whitelisted
function (abs, sign, step, at0, min, max, atan2) is refused (:class:`NonSmoothError`): the
remainder bound of roa_cli.lower.remainder needs second derivatives.
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from roa_cli.errors import RoaError
from roa_cli.expr.nodes import Bin, Call, Delayed, Neg, Node, Num, Sym, walk

#: functions whose derivatives jump: the Taylor remainder does not apply
NON_SMOOTH = frozenset({"abs", "sign", "step", "at0", "min", "max"})
#: ulps added on each side of every result
ULPS = 4


class NonSmoothError(RoaError):
    """The right-hand side is not twice continuously differentiable (exit code 2)."""

    exit_code = 2

    def __init__(self, message: str, key: str = ""):
        super().__init__(message)
        self.key = key


def check_smooth(node: Node, where: str = "rhs") -> None:
    """Raise :class:`NonSmoothError` if ``node`` uses a function with a kink or a jump."""
    for n in walk(node):
        if isinstance(n, Call) and n.func in NON_SMOOTH:
            raise NonSmoothError(f"{where} uses {n.func}(), which is not twice continuously "
                                 f"differentiable: the Taylor bound of the nonlinearity (and "
                                 f"hence roa lower) does not apply", key=where)
        if isinstance(n, Delayed):
            raise TypeError("interval evaluation needs canonical trees (no Delayed nodes)")


def _out(lo, hi):
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    for _ in range(ULPS):
        lo = np.nextafter(lo, -np.inf)
        hi = np.nextafter(hi, np.inf)
    return lo, hi


def _mul(a, b):
    p = np.stack([a[0] * b[0], a[0] * b[1], a[1] * b[0], a[1] * b[1]])
    p = np.where(np.isnan(p), np.inf, p)   # 0 * inf: the enclosure is unbounded
    return _out(p.min(axis=0), p.max(axis=0))


def _whole(lo, hi, bad):
    """The enclosure with the boxes ``bad`` widened to the whole line."""
    return np.where(bad, -np.inf, lo), np.where(bad, np.inf, hi)


def _div(a, b):
    bad = (b[0] <= 0) & (b[1] >= 0)
    safe = (np.where(bad, 1.0, b[0]), np.where(bad, 1.0, b[1]))
    lo, hi = _mul(a, (1.0 / safe[1], 1.0 / safe[0]))
    return _whole(lo, hi, bad)


def _ipow(a, k: int):
    """a ** k for an integer k >= 0 (exact monotonicity rules)."""
    lo, hi = a
    if k == 0:
        return np.ones_like(lo), np.ones_like(hi)
    pl, ph = lo ** k, hi ** k
    if k % 2 == 1:
        return _out(pl, ph)
    mag_hi = np.maximum(pl, ph)
    mag_lo = np.where((lo <= 0) & (hi >= 0), 0.0, np.minimum(pl, ph))
    return _out(mag_lo, mag_hi)


def _monotone(f, a, increasing=True):
    if increasing:
        return _out(f(a[0]), f(a[1]))
    return _out(f(a[1]), f(a[0]))


def _periodic(a, phase: float):
    """cos(x - phase) over [lo, hi]: extrema where x - phase is a multiple of pi."""
    lo, hi = a[0] - phase, a[1] - phase
    wide = (hi - lo) >= 2 * math.pi
    c_lo, c_hi = np.cos(lo), np.cos(hi)
    low = np.minimum(c_lo, c_hi)
    high = np.maximum(c_lo, c_hi)
    # a maximum 2k pi inside?  a minimum (2k + 1) pi inside?
    k_max = np.ceil(lo / (2 * math.pi))
    has_max = k_max * 2 * math.pi <= hi
    k_min = np.ceil((lo - math.pi) / (2 * math.pi))
    has_min = k_min * 2 * math.pi + math.pi <= hi
    high = np.where(has_max | wide, 1.0, high)
    low = np.where(has_min | wide, -1.0, low)
    lo2, hi2 = _out(low, high)
    return np.maximum(lo2, -1.0), np.minimum(hi2, 1.0)


def _call(func: str, args):
    if func == "sin":
        return _periodic(args[0], math.pi / 2)
    if func == "cos":
        return _periodic(args[0], 0.0)
    if func == "exp":
        return _monotone(np.exp, args[0])
    if func in ("log", "sqrt"):
        a0, a1 = args[0]
        bad = (a0 <= 0) if func == "log" else (a0 < 0)
        safe = (np.where(bad, 1.0, a0), np.where(bad, 1.0, a1))
        lo, hi = _monotone(np.log if func == "log" else np.sqrt, safe)
        return _whole(np.maximum(lo, 0.0) if func == "sqrt" else lo, hi, bad)
    if func in ("tanh", "sinh", "atan"):
        return _monotone(getattr(np, {"atan": "arctan"}.get(func, func)), args[0])
    if func in ("asin", "acos"):
        a0, a1 = args[0]
        bad = (a0 < -1) | (a1 > 1)
        safe = (np.where(bad, 0.0, a0), np.where(bad, 0.0, a1))
        f = np.arcsin if func == "asin" else np.arccos
        lo, hi = _monotone(f, safe, increasing=(func == "asin"))
        return _whole(lo, hi, bad)
    if func == "cosh":
        lo, hi = args[0]
        m = np.maximum(np.cosh(lo), np.cosh(hi))
        low = np.where((lo <= 0) & (hi >= 0), 1.0, np.minimum(np.cosh(lo), np.cosh(hi)))
        return _out(low, m)
    if func == "tan":
        lo, hi = args[0]
        k = np.floor((lo + math.pi / 2) / math.pi)
        bad = k * math.pi + math.pi / 2 <= hi
        t_lo, t_hi = _monotone(np.tan, args[0])
        return _whole(t_lo, t_hi, bad)
    raise NonSmoothError(f"{func}() has no interval extension in roa lower")


def _power(a, b):
    if np.all(b[0] == b[1]):
        e = float(b[0].flat[0]) if np.ndim(b[0]) else float(b[0])
        if np.all(b[0] == e) and e == int(e) and abs(e) <= 64:
            k = int(e)
            if k >= 0:
                return _ipow(a, k)
            return _div((np.ones_like(a[0]), np.ones_like(a[0])), _ipow(a, -k))
    # general power: exp(b log a), a > 0
    return _call("exp", [_mul(b, _call("log", [a]))])


def evaluate(node: Node, boxes: Mapping[str, tuple[np.ndarray, np.ndarray]],
             values: Mapping[str, float]):
    """Enclosure (lo, hi) of ``node`` over the boxes; names in ``boxes`` are intervals, names
    in ``values`` points; (-inf, inf) for a box that leaves the domain."""
    shape = np.shape(next(iter(boxes.values()))[0]) if boxes else ()
    memo: dict[Node, tuple] = {}

    def ev(n: Node):
        hit = memo.get(n)
        if hit is not None:
            return hit
        if isinstance(n, Num):
            out = (np.full(shape, n.value), np.full(shape, n.value))
        elif isinstance(n, Sym):
            if n.name in boxes:
                lo, hi = boxes[n.name]
                out = (np.broadcast_to(np.asarray(lo, float), shape),
                       np.broadcast_to(np.asarray(hi, float), shape))
            elif n.name in values:
                v = float(values[n.name])
                out = (np.full(shape, v), np.full(shape, v))
            else:
                raise KeyError(f"unknown name {n.name!r} in interval evaluation")
        elif isinstance(n, Neg):
            a = ev(n.arg)
            out = (-a[1], -a[0])
        elif isinstance(n, Bin):
            a, b = ev(n.left), ev(n.right)
            if n.op == "+":
                out = _out(a[0] + b[0], a[1] + b[1])
            elif n.op == "-":
                out = _out(a[0] - b[1], a[1] - b[0])
            elif n.op == "*":
                out = _mul(a, b)
            elif n.op == "/":
                out = _div(a, b)
            else:
                out = _power(a, b)
        elif isinstance(n, Call):
            out = _call(n.func, [ev(x) for x in n.args])
        else:
            raise TypeError(f"cannot evaluate {n!r} over intervals")
        memo[n] = out
        return out

    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        lo, hi = ev(node)
    bad = np.isnan(lo) | np.isnan(hi)
    return _whole(lo, hi, bad)


def magnitude(node: Node, boxes, values) -> np.ndarray:
    """An upper bound of |node| over each box."""
    lo, hi = evaluate(node, boxes, values)
    return np.maximum(np.abs(lo), np.abs(hi))
