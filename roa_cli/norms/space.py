"""The norms of the state space X (sec:SelectionOfTheBanachSpace): ``pc``, ``quotient``, ``m2``.

Every norm here is built from two parts of a function phi on [-tau_max, 0] (an initial function
or a state x_t, x_t(theta) = x(t + theta)):

- the *history part* of the components whose whole history counts (index ``history_idx``):
  ``sup_theta ||phi^I(theta)||_2`` (kind ``"sup"``) or ``(int ||phi^I(theta)||_2^2 dtheta)^(1/2)``
  (kind ``"l2"``);
- the *point part* ``||phi^P(0)||_2`` of the components that count only by their value at 0
  (index ``point_idx``);

joined by an outer p-norm, p in {1, 2, inf}:

=========  ==========================  ==================  ==================  =========
space      norm                        history part        point part          outer
=========  ==========================  ==================  ==================  =========
pc         sup ||phi(theta)||_2        sup, all states     none                (any)
quotient   eq:QNorm, eq:QNorm_PC       sup, ``history``    the other states    ``outer``
m2         ||phi(0)||_2 + ||phi||_L2   l2, all states      all states          1 (a sum)
=========  ==========================  ==================  ==================  =========

The registry :data:`NORMS` maps a ``norm.space`` name to its class; :func:`make_norm` builds one
from a :class:`~roa_cli.study.schema.NormSpec`. Each norm is evaluated

- of a batch of initial functions given as a callable (:meth:`Norm.of_function`),
- of a batch of Hermite tables, exactly for the interpolant (:meth:`Norm.of_table`),
- of constants (:meth:`Norm.of_constant`),
- along trajectories: r(t_k) = ||x_{t_k}|| on a uniform output grid, whole or streamed in
  chunks (:meth:`Norm.sliding`, :meth:`Norm.sliding_state`).

The methods hand the work to the package's modules: ``functions`` (callables), ``tables`` and
``cubic`` (Hermite tables), ``window`` and ``sliding`` (trajectories; their compiled loops in
``loops``), ``pointwise`` (the two parts at one point and the outer norm).

Shapes: batches first, (B, J, n) for functions at J times, (B, N, n) for trajectory samples.
See docs/norms.md for the precise definitions and the accuracy of each evaluation.
"""

from __future__ import annotations

import abc
import math
from typing import ClassVar, Optional, Sequence

import numpy as np

from roa_cli.dde.initial import HistoryTable
from roa_cli.errors import StudyError
from roa_cli.expr.parse import suggestion
from roa_cli.norms.functions import OneSided, PhiCallable, function_norm
from roa_cli.norms.pointwise import OUTER_P, euclid, outer_norm
from roa_cli.norms.sliding import SlidingState
from roa_cli.norms.tables import table_norm
from roa_cli.norms.window import InitialWindow, initial_window


class Norm(abc.ABC):
    """A norm of the state space (see the module docstring for the parts it is made of).

    Contract of a norm class: the class attributes ``name`` and ``history_kind`` ("sup" or
    "l2"), a classmethod ``from_spec(spec, states, tau_max)``; everything else is shared.
    Attributes: ``states``, ``tau_max``, ``history_idx``, ``point_idx`` (int arrays), ``outer``.
    """

    name: ClassVar[str] = ""
    history_kind: ClassVar[str] = "sup"

    def __init__(self, states: Sequence[str], tau_max: float, history_idx: Sequence[int],
                 point_idx: Sequence[int], outer: float = 2.0):
        tau_max = float(tau_max)
        if not (math.isfinite(tau_max) and tau_max >= 0.0):
            raise ValueError(f"tau_max must be finite and >= 0, got {tau_max}")
        self.states = tuple(states)
        self.n = len(self.states)
        self.tau_max = tau_max
        self.history_idx = np.asarray(sorted(set(int(i) for i in history_idx)), dtype=int)
        self.point_idx = np.asarray(sorted(set(int(i) for i in point_idx)), dtype=int)
        self.outer = float(outer)

    @classmethod
    @abc.abstractmethod
    def from_spec(cls, spec, states: tuple[str, ...], tau_max: float) -> "Norm":
        """Provided by each subclass (see the class docstring)."""

    def __repr__(self) -> str:
        hist = [self.states[i] for i in self.history_idx]
        point = [self.states[i] for i in self.point_idx]
        return (f"{type(self).__name__}(history={hist}, point={point}, outer={self.outer}, "
                f"tau_max={self.tau_max})")

    @property
    def history_states(self) -> tuple[str, ...]:
        return tuple(self.states[i] for i in self.history_idx)

    # -- the two parts ---------------------------------------------------------------------
    def history_values(self, x: np.ndarray) -> np.ndarray:
        """||x^I||_2 of points x (..., n) -> (...)."""
        return euclid(x, self.history_idx)

    def point_values(self, x: np.ndarray) -> np.ndarray:
        """||x^P||_2 of points x (..., n) -> (...)."""
        return euclid(x, self.point_idx)

    def combine(self, history: np.ndarray, point: np.ndarray) -> np.ndarray:
        """The outer norm of (history part, point part)."""
        return outer_norm(history, point, self.outer)

    # -- constants -------------------------------------------------------------------------
    def of_constant(self, x: np.ndarray) -> np.ndarray:
        """The norm of the constant functions phi(theta) = x: x (B, n) -> (B,)."""
        x = np.asarray(x, dtype=float)
        h = self.history_values(x)
        if self.history_kind == "l2":
            h = h * math.sqrt(self.tau_max)
        return self.combine(h, self.point_values(x))

    # -- callables -------------------------------------------------------------------------
    def of_function(self, phi: PhiCallable, breaks: np.ndarray, batch: int, *,
                    one_sided: Optional[OneSided] = None, grid: int = 4096,
                    history: Optional[OneSided] = None,
                    constant_history: bool = False) -> np.ndarray:
        """The norm of B initial functions given as a vectorised callable -> (B,).

        ``phi(theta)``: theta (J,) shared by all rows or (B, J) one row of times per function
        -> (B, J, n), the point values of phi. ``breaks``: the theta where phi may jump (0 may
        be among them). ``one_sided(theta (J,), side)`` with side "left"/"right", if given,
        returns the one-sided limits phi(theta-) / phi(theta+); otherwise they are taken at
        theta -/+ eps, eps = 64 ulp(max(tau_max, 1)). ``history(theta, side)``, if given,
        returns only the history components phi[..., history_idx] (B, J, len(history_idx))
        for side "point", "left" or "right": the same numbers as phi and one_sided there, for
        less work (the history part never needs the other states). ``constant_history``: the
        caller knows that phi's history components do not depend on theta (no theta in their
        expressions, no jumps): then the sup is their value at 0, which is what the grid and
        the refinement would find at every point (the same number; l2 norms are computed as
        always; so are functions with a nan history value). The method:
        roa_cli.norms.functions.function_norm.
        """
        return function_norm(self, phi, breaks, batch, one_sided=one_sided, grid=grid,
                             history=history, constant_history=constant_history)

    # -- tables ----------------------------------------------------------------------------
    def of_table(self, table: HistoryTable) -> np.ndarray:
        """The norm of the cubic Hermite interpolants of a table -> (B,), exact up to rounding
        (roa_cli.norms.tables.table_norm). The table must start at -tau_max (a longer table
        is cut at -tau_max)."""
        return table_norm(self, table)

    # -- sliding windows -------------------------------------------------------------------
    def initial_window(self, table: HistoryTable, dt: float) -> InitialWindow:
        """The exact initial part of every window that starts before 0 (see InitialWindow)."""
        return initial_window(self, table, dt)

    def sliding_state(self, initial: InitialWindow) -> SlidingState:
        """A streaming evaluator of r(t_k) = ||x_{t_k}||; feed it samples with ``push``."""
        return SlidingState(self, initial)

    def sliding(self, initial: InitialWindow, samples: np.ndarray) -> np.ndarray:
        """r(t_k) = ||x_{t_k}|| for samples (B, N, n) at t_k = k dt (sample 0 is x(0)) -> (B, N).

        sup kinds: max(S(t_k - tau), max of ||x^I(t_j)|| over the samples in the window),
        joined with ||x^P(t_k)||; l2: ||x(t_k)||_2 + sqrt(exact initial part + trapezoid on the
        samples' ||x^I||^2, the window's first partial panel linearly interpolated)."""
        return self.sliding_state(initial).push(samples)


class PCNorm(Norm):
    """PC([-tau, 0], R^n) with the uniform norm sup_theta ||phi(theta)||_2
    (sec:consequecesSpace)."""

    name = "pc"
    history_kind = "sup"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        return cls(states, tau_max, range(len(states)), (), spec.outer)


class QuotientNorm(Norm):
    """The quotient space Q (eq:QuotientSpace) with ||phi||_Q of eq:QNorm over PC:
    ||( sup ||phi^I(theta)||_2 , ||phi^II(0)||_2 )||_outer; eq:QNorm_PC is outer = 2."""

    name = "quotient"
    history_kind = "sup"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        hist = []
        for k, s in enumerate(spec.history):
            if s not in states:
                raise StudyError(f"unknown state '{s}' in norm.history"
                                 f"{suggestion(s, states)}", key=f"norm.history[{k}]")
            hist.append(states.index(s))
        point = [i for i in range(len(states)) if i not in hist]
        return cls(states, tau_max, hist, point, spec.outer)


class M2Norm(Norm):
    """M^2 = R^n x L^2: ||phi||_M2 = ||phi(0)||_2 + (int_{-tau}^0 ||phi(theta)||_2^2
    dtheta)^(1/2) (the remark on time scale transformations)."""

    name = "m2"
    history_kind = "l2"

    @classmethod
    def from_spec(cls, spec, states, tau_max):
        everything = range(len(states))
        return cls(states, tau_max, everything, everything, 1.0)


#: norm.space -> norm class
NORMS: dict[str, type[Norm]] = {cls.name: cls for cls in (PCNorm, QuotientNorm, M2Norm)}


def make_norm(spec, states: Sequence[str], tau_max: float) -> Norm:
    """The norm of a :class:`~roa_cli.study.schema.NormSpec` on the given states and delay."""
    states = tuple(states)
    cls = NORMS.get(spec.space)
    if cls is None:
        raise StudyError(f"unknown norm space '{spec.space}'{suggestion(spec.space, list(NORMS))}"
                         f" (expected one of {', '.join(NORMS)})", key="norm.space")
    if float(spec.outer) not in OUTER_P:
        raise StudyError(f"outer must be 1, 2 or inf, got {spec.outer}", key="norm.outer")
    return cls.from_spec(spec, states, float(tau_max))
