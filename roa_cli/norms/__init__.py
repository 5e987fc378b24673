"""The norms of the state space X (sec:SelectionOfTheBanachSpace): the norm classes and
make_norm are in ``space`` (see its docstring for the package's modules)."""

from roa_cli.norms.space import NORMS, M2Norm, Norm, PCNorm, QuotientNorm, make_norm

__all__ = ["NORMS", "M2Norm", "Norm", "PCNorm", "QuotientNorm", "make_norm"]
