"""The base of every primary family (sec:primary, eq:initFuncFamily): :class:`Family`, a batch
of initial functions phi(theta; p) with its tables and exact norms. Expression families are in
:mod:`roa_cli.families.expression`, basis families in :mod:`roa_cli.families.basis`."""

from __future__ import annotations

import abc
import logging
import math
from typing import Mapping, Optional, Sequence

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.errors import StudyError
from roa_cli.norms import Norm
from roa_cli.norms.cubic import hermite_coefficients
from roa_cli.study.limits import MAX_RADIUS

log = logging.getLogger(__name__)

SIDES = ("point", "left", "right")
#: fractions inside each table segment where the Hermite error is checked
_CHECK_U = (0.5, 0.5 - math.sqrt(3) / 6, 0.5 + math.sqrt(3) / 6)


def _theta2d(theta) -> np.ndarray:
    th = np.asarray(theta, dtype=float)
    if th.ndim == 0:
        th = th[None]
    if th.ndim == 1:
        return th[None, :]
    if th.ndim == 2:
        return th
    raise ValueError(f"theta must be (J,) or (B, J), got shape {th.shape}")


class Family(abc.ABC):
    """A batch-evaluable family phi(theta; p) on [-tau_max, 0] (sec:primary).

    Subclasses provide ``_evaluate(theta2d, P, side, derivative) -> (B, J, n)`` and
    ``_roots(P) -> (breaks, jump_nodes)``; the tables and norms are built here.
    Attributes: ``name``, ``params`` (m names), ``states`` (n names), ``tau_max``;
    ``locations``: state -> where its phi is written (``file``/``line``/``key`` of an
    InputError, :func:`make_family`), so a bad phi value names the study's line.
    """

    locations: Mapping[str, dict] = {}

    def __init__(self, name: str, params: Sequence[str], states: Sequence[str], tau_max: float):
        self.name = name
        self.params = tuple(params)
        self.states = tuple(states)
        self.n = len(self.states)
        self.tau_max = float(tau_max)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, params={self.params})"

    @property
    def m(self) -> int:
        return len(self.params)

    def rows(self, P) -> np.ndarray:
        """P as a (B, m) float array ((m,) is one row)."""
        P = np.asarray(P, dtype=float)
        if P.ndim == 1:
            P = P[None, :]
        if P.ndim != 2 or P.shape[1] != self.m:
            raise ValueError(f"family '{self.name}' takes parameter rows of length {self.m}, "
                             f"got shape {P.shape}")
        return P

    # -- evaluation ------------------------------------------------------------------------
    def phi(self, theta, P, side: str = "point") -> np.ndarray:
        """phi(theta; p) for every row of P: theta (J,) or (B, J) -> (B, J, n).

        ``side``: "point" (the function's value), "left"/"right" (one-sided limits, which
        differ from the value only at the breaks)."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}")
        P = self.rows(P)
        return self._shape(self._evaluate(_theta2d(theta), P, side, False), P, theta)

    def dphi(self, theta, P, side: str = "point") -> np.ndarray:
        """d phi / d theta (symbolic), like :meth:`phi`; one-sided at kinks."""
        if side not in SIDES:
            raise ValueError(f"side must be one of {SIDES}")
        P = self.rows(P)
        return self._shape(self._evaluate(_theta2d(theta), P, side, True), P, theta)

    #: subclasses whose _evaluate returns a new float array may have it returned as it is
    _fresh_evaluate = False

    def _shape(self, out, P, theta) -> np.ndarray:
        want = (P.shape[0], _theta2d(theta).shape[1], self.n)
        if self._fresh_evaluate and out.shape == want and out.dtype == np.float64:
            return out
        return np.array(np.broadcast_to(out, want), dtype=float)

    @abc.abstractmethod
    def _evaluate(self, theta2d, P, side, deriv) -> np.ndarray:
        """Provided by each subclass (see the class docstring)."""

    @abc.abstractmethod
    def _roots(self, P) -> tuple[np.ndarray, np.ndarray]:
        """Provided by each subclass (see the class docstring)."""

    # -- breaks ----------------------------------------------------------------------------
    def breaks(self, P) -> np.ndarray:
        """(K,) sorted theta in [-tau_max, 0] where some row's phi or phi' may jump: the roots
        of every switch and kink argument over all rows, and 0."""
        brk, _ = self._roots(self.rows(P))
        return np.unique(np.concatenate((brk, [0.0])))

    # -- tables ----------------------------------------------------------------------------
    def table(self, P, nodes_per_unit: Optional[float] = None, rtol: float = 1e-10,
              max_segments: int = 1 << 14) -> HistoryTable:
        """The batch as a cubic Hermite table on shared nodes (dde/initial.py).

        The nodes are uniform on each piece between breaks; every root of a switch or kink
        is a repeated node (left value and slope first, then the right ones). With
        ``nodes_per_unit`` the density is fixed; otherwise each piece starts at 8 segments
        and is refined (by the h^4 law of the error, at least doubling) until the
        interpolant is within rtol / 2 of phi (relative to the row's largest |phi| at the
        nodes) at three points inside every segment, up to ``max_segments`` per piece (a
        warning is logged if that does not suffice).
        """
        P = self.rows(P)
        B, n, tau = P.shape[0], self.n, self.tau_max
        brk, jumps = self._roots(P)
        breaks = np.unique(np.concatenate((brk, [0.0])))
        if tau == 0.0:
            v = self.phi(np.zeros(1), P)
            return HistoryTable(np.zeros(2), np.repeat(v, 2, axis=1), np.zeros((B, 2, n)),
                                breaks)
        inner = np.unique(jumps[(jumps > -tau) & (jumps < 0.0)])
        knots = np.concatenate(([-tau], inner, [0.0]))
        jump_at_zero = bool(np.any(jumps == 0.0))
        lengths = np.diff(knots)
        if nodes_per_unit is not None:
            segs = np.maximum(1, np.ceil(lengths * float(nodes_per_unit))).astype(int)
        else:
            segs = np.full(lengths.size, 8)
        tiny = lengths <= 1e-9 * tau
        segs[tiny] = 1
        while True:
            theta, sides, piece = self._nodes(knots, segs, jump_at_zero)
            values = np.empty((B, theta.size, n))
            slopes = np.empty((B, theta.size, n))
            for side in SIDES:
                sel = np.flatnonzero(sides == side)
                if sel.size:
                    if sel[-1] - sel[0] + 1 == sel.size:     # a run of nodes: a slice
                        sel = slice(int(sel[0]), int(sel[-1]) + 1)
                    values[:, sel] = self.phi(theta[sel], P, side)
                    slopes[:, sel] = self.dphi(theta[sel], P, side)
            self._require_finite(theta, values, P)
            slopes = _repair_slopes(theta, values, slopes)
            if nodes_per_unit is not None:
                break
            tol = rtol / 2.0
            err = self._check(theta, piece, values, slopes, P)
            bad = (err > tol) & ~tiny
            grow = bad & (segs < max_segments)
            if not grow.any():
                if bad.any():
                    log.warning("family '%s': Hermite table not within %g of phi with %d "
                                "segments per piece", self.name, rtol, max_segments)
                break
            # the cubic Hermite error scales as h^4: aim at the tolerance, at least doubling
            with np.errstate(over="ignore", invalid="ignore"):
                factor = np.clip(1.2 * (err[grow] / tol) ** 0.25, 2.0, 16.0)
            factor = np.where(np.isfinite(factor), factor, 16.0)
            segs[grow] = np.minimum(max_segments, np.ceil(segs[grow] * factor)).astype(int)
        return HistoryTable(theta, values, slopes, breaks)

    def _require_finite(self, theta, values, P) -> None:
        """Refuse phi values that are not finite or beyond limits.MAX_RADIUS (norms square
        the values; beyond it they overflow)."""
        with np.errstate(invalid="ignore"):
            bad = ~(np.abs(values) <= MAX_RADIUS)
        if bad.any():
            b, j, i = (int(v[0]) for v in np.nonzero(bad))
            p = ", ".join(f"{k} = {v:g}" for k, v in zip(self.params, P[b]))
            what = ("is not finite" if not np.isfinite(values[b, j, i])
                    else f"is beyond the limit of {MAX_RADIUS:g} in magnitude")
            raise StudyError(f"family '{self.name}': phi of {self.states[i]} {what} ("
                             f"{values[b, j, i]:g}) at theta = {theta[j]:g} for "
                             f"{p or 'the family'}", **self.locations.get(self.states[i], {}))

    @staticmethod
    def _nodes(knots, segs, jump_at_zero):
        """Nodes of the pieces (each piece's first node 'right', last 'left', the others
        'point'), the repeated node at 0 for a jump there, and each segment's piece."""
        thetas, sides, piece = [], [], []
        for i in range(knots.size - 1):
            t = np.linspace(knots[i], knots[i + 1], segs[i] + 1)
            s = np.full(t.size, "point", dtype=object)
            s[0], s[-1] = "right", "left"
            thetas.append(t)
            sides.append(s)
            piece.append(np.full(segs[i], i))
            if i < knots.size - 2:
                piece.append(np.array([-1]))            # the zero-length segment of a jump
        if jump_at_zero:
            thetas.append(np.zeros(1))
            sides.append(np.array(["point"], dtype=object))
            piece.append(np.array([-1]))
        return (np.concatenate(thetas), np.concatenate(sides).astype(str),
                np.concatenate(piece))

    def _check(self, theta, piece, values, slopes, P) -> np.ndarray:
        """Per piece: the largest relative miss of the interpolant at the check points."""
        npieces = int(piece.max()) + 1
        h = np.diff(theta)
        seg = np.flatnonzero(piece >= 0)
        a = hermite_coefficients(values[:, seg], slopes[:, seg], values[:, seg + 1],
                                 slopes[:, seg + 1], h[seg][None, :, None])
        with np.errstate(invalid="ignore", over="ignore"):
            scale = np.max(np.abs(values), axis=(1, 2))
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
        err = np.zeros(seg.size)
        for u in _CHECK_U:
            th = theta[seg] + u * h[seg]
            exact = self.phi(th, P)
            with np.errstate(invalid="ignore", over="ignore"):
                interp = a[0] + u * (a[1] + u * (a[2] + u * a[3]))
                e = np.max(np.abs(interp - exact), axis=2) / scale[:, None]
            e = np.where(np.isnan(e), np.inf, e)
            err = np.maximum(err, np.max(e, axis=0, initial=0.0))
        worst = np.zeros(npieces)
        np.maximum.at(worst, piece[seg], err)
        return worst

    # -- norms -----------------------------------------------------------------------------
    def norms(self, P, norm: Norm) -> np.ndarray:
        """||phi(.; p)||_X of every row (exact, :meth:`Norm.of_function`) -> (B,)."""
        P = self.rows(P)
        idx = tuple(int(i) for i in norm.history_idx)
        return norm.of_function(lambda th: self.phi(th, P), self.breaks(P), P.shape[0],
                                one_sided=lambda th, side: self.phi(th, P, side),
                                history=lambda th, side: self.states_of(th, P, side, idx),
                                constant_history=self.constant_in_theta(idx))

    def constant_in_theta(self, states: tuple[int, ...]) -> bool:
        """Whether phi's components ``states`` are known not to depend on theta (then their
        sup norm is their value at 0). False unless a subclass can tell."""
        return False

    def states_of(self, theta, P, side: str, states: tuple[int, ...]) -> np.ndarray:
        """phi(theta; p)[..., states] (B, J, len(states)), like :meth:`phi` (the same numbers);
        subclasses may evaluate only those states. The result may be a read-only view."""
        return self.phi(theta, P, side)[..., list(states)]


def _repair_slopes(theta, values, slopes) -> np.ndarray:
    """Non-finite slopes (phi' infinite, e.g. sqrt(-theta) at 0) -> the adjacent secant."""
    bad = ~np.isfinite(slopes) & np.isfinite(values)
    if not bad.any():
        return slopes
    log.warning("non-finite slope of an initial function replaced by a secant")
    out = slopes.copy()
    h = np.diff(theta)
    for j in np.unique(np.nonzero(bad)[1]):
        if j + 1 < theta.size and h[j] > 0:
            sec = (values[:, j + 1] - values[:, j]) / h[j]
        elif j > 0 and h[j - 1] > 0:
            sec = (values[:, j] - values[:, j - 1]) / h[j - 1]
        else:
            continue
        out[:, j] = np.where(bad[:, j], sec, out[:, j])
    return out


# ------------------------------------------------------------------------------------------------
# families written as expressions


