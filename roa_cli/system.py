"""The compiled right-hand side x'(t) = f(x(t), x(t - tau_1), ..., x(t - tau_K)).

This is eq:RFDE with F(x_t) as in eq:RFDE_singleDelay, generalised to K distinct delays.

:func:`compile_system` resolves a :class:`SystemSpec` with numbers: parameters (with
overrides), then the constants in order, then the delays, which are merged by value into K
distinct delays tau_1 < ... < tau_K (equal values written differently are one delay). In the
rhs trees every delayed term ``x_i(t - d)`` is replaced by a synthetic name for (k, i), so both
backends and the Jacobians see plain variables:

- numpy (reference): ``rhs(x, xd)`` with x (B, n), xd (K, B, n) -> (B, n);
- numba kernels (``numba_rhs``/``numba_jac``) on one point, see :mod:`roa_cli.expr.codegen`.

The Jacobians are those of the linearisation used for stability and Hopf points
(sec:BifApproach): A0 = df/dx(t), A_k = df/dx(t - tau_k). Parameter derivatives hold delays
fixed (a delay's own dependence on a parameter is given separately by :meth:`System.ddelay`).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from roa_cli.errors import ExpressionError, InputError
from roa_cli.expr import codegen
from roa_cli.expr.compile import compile_numpy_many, evaluate_constant
from roa_cli.expr.diff import add, derivative, mul
from roa_cli.expr.nodes import Bin, Delayed, Node, Num, Sym, substitute, to_text, walk
from roa_cli.expr.parse import suggestion
from roa_cli.study.schema import SystemSpec

log = logging.getLogger(__name__)

#: delays closer than this (relative) are the same delay: rewriting (tau vs 2*tau/2) may
#: change the last bit
MERGE_RTOL = 1e-12


def delayed_symbol(k: int, i: int, state: str) -> str:
    """The synthetic variable name of x_i(t - tau_k); '@' keeps it apart from study names."""
    return f"{state}@{k}"


@dataclass(frozen=True)
class _Symbolic:
    """The value-independent part of a system with a given delay grouping (cached)."""

    states: tuple[str, ...]
    canonical_rhs: tuple[Node, ...]
    variables: tuple[str, ...]
    delayed_vars: tuple[tuple[int, int, str], ...]   # (k, i, name)


_JAC_CACHE: dict[tuple, tuple] = {}


class System:
    """A compiled system; build it with :func:`compile_system`.

    Attributes (see the module docstring for shapes): ``spec``, ``states``, ``n``, ``values``
    (parameters then constants), ``delays`` (K distinct values, ascending), ``delay_nodes``
    (one representative tree each), ``delayed_states`` (per k, the state indices read with
    delay tau_k), ``history_states`` (states delayed anywhere: ``history: auto``),
    ``tau_max`` (0 without delays), ``canonical_rhs`` (rhs trees over ``variables``: the
    states, then one synthetic name per (k, i)), ``overrides``.
    """

    def __init__(self, spec: SystemSpec, overrides: Mapping[str, float], values: dict,
                 delays: tuple[float, ...], delay_nodes: tuple[Node, ...],
                 delayed_states: tuple[tuple[int, ...], ...], symbolic: _Symbolic):
        self.spec = spec
        self.overrides = dict(overrides)
        self.states = spec.states
        self.n = len(spec.states)
        self.values = values
        self.delays = delays
        self.delay_nodes = delay_nodes
        self.delayed_states = delayed_states
        self.history_states = tuple(sorted({i for ks in delayed_states for i in ks}))
        self.tau_max = max(delays) if delays else 0.0
        self._sym = symbolic
        self.canonical_rhs = symbolic.canonical_rhs
        self.variables = symbolic.variables
        self._rhs = compile_numpy_many(self.canonical_rhs, self.variables, values)
        self._jac: Callable | None = None
        self._jac_slots: list[tuple[int, int, int]] = []
        self._param_cache: dict[str, Callable] = {}
        self._numba: dict[str, Callable] = {}
        #: x_e of a system in deviation coordinates (compile_system's ``shift``), else None
        self.shift: tuple[float, ...] | None = None

    # -- structure -------------------------------------------------------------------------
    @property
    def K(self) -> int:
        return len(self.delays)

    def delayed_symbol(self, k: int, i: int) -> str:
        """The variable of ``canonical_rhs`` that stands for x_i(t - tau_k)."""
        return delayed_symbol(k, i, self.states[i])

    def __repr__(self) -> str:
        return f"System(states={self.states}, delays={self.delays})"

    # -- numpy backend ---------------------------------------------------------------------
    def _args(self, x: np.ndarray, xd: np.ndarray | None) -> list[np.ndarray]:
        x = np.asarray(x, dtype=float)
        if xd is None and self.K == 0:
            xd = np.zeros((0,) + x.shape)
        xd = np.asarray(xd, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n:
            raise ValueError(f"x must have shape (B, {self.n}), got {x.shape}")
        if xd.shape != (self.K,) + x.shape:
            raise ValueError(f"xd must have shape ({self.K}, B, {self.n}), got {xd.shape}")
        args = [x[:, i] for i in range(self.n)]
        args += [xd[k, :, i] for k, i, _ in self._sym.delayed_vars]
        return args

    def rhs(self, x: np.ndarray, xd: np.ndarray) -> np.ndarray:
        """f(x(t), x(t - tau_1), ...): x (B, n), xd (K, B, n) -> (B, n).

        xd[k, b, i] = x_i(t - tau_k) of row b; only the entries of ``delayed_states[k]`` are
        read. Without delays (K = 0) ``xd`` may be None."""
        cols = self._rhs(*self._args(x, xd))
        return np.stack(cols, axis=-1)

    def equilibrium_residual(self, x: np.ndarray) -> np.ndarray:
        """f(x, x, ..., x) for x (B, n) -> (B, n): zero at an equilibrium."""
        x = np.asarray(x, dtype=float)
        return self.rhs(x, np.broadcast_to(x, (self.K,) + x.shape))

    def jacobian_trees(self) -> tuple[tuple[tuple[Node, ...], ...],
                                      tuple[tuple[tuple[Node, ...], ...], ...]]:
        """Derivative trees: A0[i][j] = d f_i / d x_j(t), A[k][i][j] = d f_i / d x_j(t-tau_k).

        Cached per rhs structure (shared by systems that differ only in values)."""
        sym = self._sym
        key = (sym.canonical_rhs, sym.variables)
        hit = _JAC_CACHE.get(key)
        if hit is None:
            n, K = self.n, self.K
            a0 = tuple(tuple(derivative(f, s) for s in self.states) for f in sym.canonical_rhs)
            names = {(k, i): name for k, i, name in sym.delayed_vars}
            ad = tuple(tuple(tuple(derivative(f, names[(k, j)]) if (k, j) in names else Num(0.0)
                                   for j in range(n)) for f in sym.canonical_rhs)
                       for k in range(K))
            hit = (a0, ad)
            _JAC_CACHE[key] = hit
        return hit

    def jac(self, x: np.ndarray, xd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A0 (B, n, n) = df_i/dx_j(t) and A (K, B, n, n) = df_i/dx_j(t - tau_k)."""
        if self._jac is None:
            a0, ad = self.jacobian_trees()
            trees, slots = [], []
            for i in range(self.n):
                for j in range(self.n):
                    if not _zero(a0[i][j]):
                        trees.append(a0[i][j])
                        slots.append((-1, i, j))
            for k in range(self.K):
                for i in range(self.n):
                    for j in range(self.n):
                        if not _zero(ad[k][i][j]):
                            trees.append(ad[k][i][j])
                            slots.append((k, i, j))
            self._jac = compile_numpy_many(trees, self.variables, self.values)
            self._jac_slots = slots
        args = self._args(x, xd)
        B = args[0].shape[0] if args else np.asarray(x).shape[0]
        A0 = np.zeros((B, self.n, self.n))
        A = np.zeros((self.K, B, self.n, self.n))
        for (k, i, j), col in zip(self._jac_slots, self._jac(*args)):
            if k < 0:
                A0[:, i, j] = col
            else:
                A[k, :, i, j] = col
        return A0, A

    # -- parameter derivatives -------------------------------------------------------------
    def _value_derivatives(self, name: str) -> dict[str, float]:
        """d value / d parameter for every parameter and constant (chain rule in order)."""
        if name not in self.spec.parameters:
            known = list(self.spec.parameters)
            raise InputError(f"'{name}' is not a parameter{suggestion(name, known)}", key=name)
        dv = {p: (1.0 if p == name else 0.0) for p in self.spec.parameters}
        for cname, tree in self.spec.constants:
            total = 0.0
            for dep in sorted(_names(tree)):
                if dv.get(dep, 0.0) != 0.0:
                    total += evaluate_constant(derivative(tree, dep), self.values) * dv[dep]
            dv[cname] = total
        return dv

    def dparam(self, x: np.ndarray, xd: np.ndarray, name: str) -> np.ndarray:
        """d f / d (parameter ``name``): (B, n), constants included by the chain rule,
        delays held fixed."""
        dv = self._value_derivatives(name)
        func = self._param_cache.get(name)
        if func is None:
            terms = [v for v, d in dv.items() if d != 0.0]
            trees = []
            for f in self.canonical_rhs:
                used = _names(f)
                total: Node = Num(0.0)
                for v in terms:
                    if v in used:
                        part = derivative(f, v)
                        if not _zero(part):
                            total = add(total, mul(part, Num(dv[v])))
                trees.append(total)
            func = compile_numpy_many(trees, self.variables, self.values)
            self._param_cache[name] = func
        return np.stack(func(*self._args(x, xd)), axis=-1)

    def ddelay(self, name: str) -> np.ndarray:
        """d tau_k / d (parameter ``name``) for each distinct delay: (K,)."""
        dv = self._value_derivatives(name)
        out = np.zeros(self.K)
        for k, node in enumerate(self.delay_nodes):
            for dep in _names(node):
                if dv.get(dep, 0.0) != 0.0:
                    out[k] += evaluate_constant(derivative(node, dep), self.values) * dv[dep]
        return out

    # -- numba backend ---------------------------------------------------------------------
    def numba_rhs(self) -> Callable:
        """The njit kernel ``rhs(x, xd, out)`` (x (n,), xd (K, n), out (n,)), compiled for
        C-contiguous float64 arrays on first use."""
        return self._kernel("rhs", codegen.rhs_source, ("x", "xd", "out"),
                            lambda: (np.zeros(self.n), np.zeros((self.K, self.n)),
                                     np.zeros(self.n)))

    def numba_rhs_tile(self) -> Callable:
        """The njit kernel ``rhs_tile(w)`` on codegen.TILE trajectories at once (x, xd and out
        in one work array, codegen.tile_layout), lane by lane equal to :meth:`numba_rhs` bit
        for bit; for the lock-step fixed-step kernel (roa_cli.dde.lockstep)."""
        size = codegen.tile_layout(self.n, self.K)["size"]
        return self._kernel("rhs_tile", codegen.rhs_tile_source, ("w",),
                            lambda: (np.zeros(size),), wide=True)

    def numba_jac(self) -> Callable:
        """The njit kernel ``jac(x, xd, A0, A)`` (A0 (n, n), A (K, n, n), all entries set)."""
        return self._kernel("jac", codegen.jac_source, ("x", "xd", "A0", "A"),
                            lambda: (np.zeros(self.n), np.zeros((self.K, self.n)),
                                     np.zeros((self.n, self.n)),
                                     np.zeros((self.K, self.n, self.n))))

    def _kernel(self, name, make_source, params, dummy, wide: bool = False) -> Callable:
        hit = self._numba.get(name)
        if hit is None:
            source = make_source(self)
            hit = codegen.compile_source(source, name, params, wide=wide)
            try:
                seconds = codegen.warm(hit, *dummy())
            except Exception as exc:   # a disk cache entry that cannot be loaded: recompile
                log.warning("numba cache for %s unusable (%s); compiling without it", name,
                            exc)
                hit = codegen.compile_source(source, name, params, disk_cache=False,
                                             wide=wide)
                seconds = codegen.warm(hit, *dummy())
            log.debug("numba %s for %s ready in %.2f s", name, self.states, seconds)
            self._numba[name] = hit
        return hit

    # -- variants ----------------------------------------------------------------------------
    def with_values(self, **overrides: float) -> "System":
        """The same system with some parameters changed (delays and constants re-evaluated;
        a shift stays the same)."""
        return compile_system(self.spec, {**self.overrides, **overrides}, shift=self.shift)


def _zero(node: Node) -> bool:
    return isinstance(node, Num) and node.value == 0.0


def _names(node: Node) -> set[str]:
    return {n.name for n in walk(node) if isinstance(n, Sym)}


def _resolve_values(spec: SystemSpec, overrides: Mapping[str, float]) -> dict[str, float]:
    values: dict[str, float] = {}
    for name, value in spec.parameters.items():
        values[name] = float(value)
    for name, value in overrides.items():
        if name not in spec.parameters:
            known = list(spec.parameters)
            what = "a constant (derived), not a parameter" if name in dict(spec.constants) \
                else "not a parameter"
            raise InputError(f"cannot set '{name}': it is {what}{suggestion(name, known)}",
                             key=name)
        values[name] = float(value)
    for name, tree in spec.constants:
        value = evaluate_constant(tree, values)
        if not math.isfinite(value):
            raise ExpressionError(f"constant '{name}' evaluates to {value}",
                                  expression=to_text(tree), key=f"system.constants.{name}")
        values[name] = value
    return values


def shift_symbol(state: str) -> str:
    """The synthetic value name of x_e's component ``state`` in a shifted system."""
    return f"{state}@e"


def compile_system(spec: SystemSpec, overrides: Mapping[str, float] | None = None,
                   shift=None) -> System:
    """Resolve values and delays of ``spec`` and compile its right-hand side.

    ``shift`` (n,), if given and not 0: the system in deviation coordinates y = x - shift,
    y' = f(y + shift, y(t - tau_k) + shift) (roa_cli.equilibrium): every state and delayed
    state in the rhs trees reads ``y_i + shift_i``, the shift being values named
    :func:`shift_symbol` that the backends inline like parameters.

    Raises :class:`ExpressionError` for a delay that is negative or not finite (naming the
    delay expression and the state), or a constant that is not finite; :class:`InputError`
    for an override that is not a parameter. A delay of 0 is allowed here.
    """
    overrides = dict(overrides or {})
    values = _resolve_values(spec, overrides)
    shift = None if shift is None or not np.any(shift) else \
        tuple(float(v) for v in np.asarray(shift, dtype=float))
    states = spec.states
    index = {s: i for i, s in enumerate(states)}

    # every delayed term, in order of appearance, with its value
    terms: list[tuple[Delayed, float]] = []
    seen: set[Delayed] = set()
    for owner, tree in zip(states, spec.rhs):
        for node in walk(tree):
            if isinstance(node, Delayed) and node not in seen:
                seen.add(node)
                value = evaluate_constant(node.delay, values)
                if not math.isfinite(value) or value < 0:
                    what = "negative" if value < 0 else "not finite"
                    raise ExpressionError(
                        f"the delay of {node.state} in the rhs of {owner} is {what} ({value})",
                        expression=to_text(node.delay), key=f"system.rhs.{owner}")
                terms.append((node, value))

    # distinct delays, ascending; values within MERGE_RTOL are one delay
    groups: list[list[tuple[Delayed, float]]] = []
    for term in sorted(terms, key=lambda tv: tv[1]):
        if groups:
            ref = groups[-1][0][1]
            if abs(term[1] - ref) <= MERGE_RTOL * max(abs(term[1]), abs(ref)):
                groups[-1].append(term)
                continue
        groups.append([term])
    delays = tuple(g[0][1] for g in groups)
    delay_nodes = tuple(g[0][0].delay for g in groups)
    delayed_states = tuple(tuple(sorted({index[d.state] for d, _ in g})) for g in groups)

    mapping: dict[Node, Node] = {}
    delayed_vars = []
    for k, g in enumerate(groups):
        for d, _ in g:
            mapping[d] = Sym(delayed_symbol(k, index[d.state], d.state))
        for i in delayed_states[k]:
            delayed_vars.append((k, i, delayed_symbol(k, i, states[i])))
    canonical = tuple(substitute(tree, mapping) for tree in spec.rhs)
    if shift is not None:
        moved: dict[Node, Node] = {}
        for i, s in enumerate(states):
            values[shift_symbol(s)] = shift[i]
            moved[Sym(s)] = Bin("+", Sym(s), Sym(shift_symbol(s)))
        for k, i, name in delayed_vars:
            moved[Sym(name)] = Bin("+", Sym(name), Sym(shift_symbol(states[i])))
        canonical = tuple(substitute(tree, moved) for tree in canonical)
    symbolic = _Symbolic(states=states, canonical_rhs=canonical,
                         variables=tuple(states) + tuple(v for _, _, v in delayed_vars),
                         delayed_vars=tuple(delayed_vars))
    system = System(spec, overrides, values, delays, delay_nodes, delayed_states, symbolic)
    system.shift = shift
    return system
