"""The resolved study: frozen dataclasses, every default filled in (docs/study-format.md).

``roa_cli.study.load`` builds these from a YAML file; everything else in roa reads only these.
Expressions are already parsed into :mod:`roa_cli.expr.nodes` trees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping, Optional

from roa_cli.expr.nodes import Node

FORMAT = "roa/1"


@dataclass(frozen=True)
class SystemSpec:
    """``system:``: x'(t) = f(x(t), x(t - tau_1), ...)."""

    states: tuple[str, ...]
    parameters: dict[str, float]
    constants: tuple[tuple[str, Node], ...]   # in order; each may use earlier ones
    rhs: tuple[Node, ...]                     # one per state, in state order
    rhs_text: tuple[str, ...]                 # the study text of each rhs (for messages)
    #: the given equilibrium (or Newton's start, with ``equilibrium_guess``) at the study's
    #: parameter values; None: none given (Newton from 0, roa_cli.equilibrium)
    equilibrium: Optional[tuple[float, ...]] = None
    constants_text: tuple[str, ...] = ()      # the study text of each constant, in order
    #: the equilibrium's expressions (of parameters and constants), one per state, and their
    #: study text; re-evaluated where parameters change (sweep, bifurcation)
    equilibrium_nodes: Optional[tuple[Node, ...]] = None
    equilibrium_text: tuple[str, ...] = ()
    #: True: ``equilibrium: {guess: ...}``, a start that Newton refines; False: exact values
    equilibrium_guess: bool = False
    #: ``domain:`` per state (lo, hi) where the rhs is defined, in the study's coordinates;
    #: None: everywhere. A trajectory leaving it is 'escaped' (docs/engine.md)
    domain: Optional[tuple[tuple[float, float], ...]] = None


@dataclass(frozen=True)
class NormSpec:
    """``norm:``: the state space X (sec:SelectionOfTheBanachSpace).

    ``space``: ``pc`` (sup of the Euclidean norm), ``quotient`` (eq:QNorm), ``m2``.
    ``history``: for ``quotient``, the state names whose whole history counts (phi^I); the
    others count only by phi(0) (phi^II). ``"auto"`` in the file is resolved to the delayed
    states. ``outer``: p of the outer norm (1, 2 or inf = float('inf')).
    """

    space: str = "quotient"
    history: tuple[str, ...] = ()
    history_auto: bool = True
    outer: float = 2.0


@dataclass(frozen=True)
class BasisSpec:
    """``basis:`` of an extended primary family: sum_i p_i b_i(theta) on ``components``."""

    kind: str                      # legendre | bernstein | trigonometric
    degree: int
    components: tuple[str, ...]

    def size(self) -> int:
        """Basis functions per component: degree + 1 (legendre, bernstein), or
        2 degree + 1 (trigonometric: 1, cos(k w theta), sin(k w theta), k = 1..degree)."""
        return 2 * self.degree + 1 if self.kind == "trigonometric" else self.degree + 1

    def param_names(self) -> tuple[str, ...]:
        """The generated coefficient names ``<state>_<i>``, i = 0..size()-1, component-major."""
        return tuple(f"{c}_{i}" for c in self.components for i in range(self.size()))


@dataclass(frozen=True)
class FamilySpec:
    """One primary family phi(theta; p) (sec:primary, eq:initFuncFamily).

    Either ``phi`` (one expression per state in theta, the family's params, parameters and
    constants; states not given are 0) or ``basis``. ``params`` is the family's parameter names
    (for a basis family: generated names ``<state>_<i>``).
    """

    name: str
    params: tuple[str, ...]
    phi: Optional[tuple[Node, ...]] = None     # one per state, in state order
    phi_text: Optional[tuple[str, ...]] = None
    basis: Optional[BasisSpec] = None


@dataclass(frozen=True)
class ScanSpec:
    """``scan:`` (sec:primary)."""

    scheme: str = "star"               # star | grid | random
    rays: int = 72
    radius: tuple[float, float] = (0.0, 3.0)
    step: float = 0.05
    tolerance: float = 1.0e-3
    grid: Optional[dict[str, tuple[float, float, int]]] = None
    samples: int = 10000
    seed: int = 0
    odd: bool = False
    batch: int = 2048                  # grid/random: initial functions per engine batch


@dataclass(frozen=True)
class SolverSpec:
    """``solver:`` (sec:SimApproach)."""

    method: str = "rk45"               # rk45 | tsit5 | bs23 | rk4
    rtol: float = 1.0e-6
    atol: float = 1.0e-8
    t_end: float = 2000.0
    converged_below: float = 1.0e-3
    diverged_above: tuple[float, ...] = (1.0e3,)   # one value, or one per state
    escaped_above: float = 2.0
    output_step: float = 0.05
    h_fixed: float = 0.05              # rk4 step
    h_max: Optional[float] = None
    #: ``t_end: auto``: t_end from the decay rate at x_e (roa_cli.equilibrium.auto_t_end);
    #: ``t_end`` then holds the fallback where there is no decay rate
    t_end_auto: bool = False


@dataclass(frozen=True)
class BifurcationSpec:
    """``bifurcation:`` (sec:BifApproach)."""

    parameter: str
    range: tuple[float, float]
    target: float
    box: Optional[dict[str, tuple[float, float]]] = None
    intervals: int = 40
    degree: int = 4


@dataclass(frozen=True)
class SweepSpec:
    """``sweep:`` (R5)."""

    parameter: str
    values: tuple[float, ...]
    families: tuple[str, ...]


@dataclass(frozen=True)
class Study:
    """A whole study file, resolved."""

    name: str
    description: str
    system: SystemSpec
    norm: NormSpec
    families: tuple[FamilySpec, ...] = ()
    scan: Optional[ScanSpec] = None
    solver: SolverSpec = field(default_factory=SolverSpec)
    bifurcation: Optional[BifurcationSpec] = None
    sweep: Optional[SweepSpec] = None
    source_path: Optional[str] = None
    source_text: Optional[str] = None
    format: str = FORMAT
    #: the top-level sections present in the file, in file order (``require`` checks these)
    sections: tuple[str, ...] = ()
    #: key path (``solver.rtol``, ``families[1].phi.x2``) -> 1-based line in the file
    lines: Mapping[str, int] = field(default_factory=dict, compare=False, repr=False)

    def where(self, key: str) -> dict:
        """``file``/``line``/``key`` for an InputError about ``key`` (line of the nearest
        enclosing key that is in the file)."""
        probe = key
        while probe and probe not in self.lines:
            cut = max(probe.rfind("."), probe.rfind("["))
            probe = probe[:cut] if cut > 0 else ""
        return {"file": self.source_path, "line": self.lines.get(probe), "key": key}

    def family(self, name: str) -> FamilySpec:
        for fam in self.families:
            if fam.name == name:
                return fam
        raise KeyError(name)
