"""Secondary initial functions (Sec:SecondaryInitialFunctions): extraction, verification,
refinement. ``run_secondary(path, ...)`` is the library side of ``roa secondary RUN.h5``."""

from roa_cli.secondary.run import SecondaryResult, run_secondary

__all__ = ["SecondaryResult", "run_secondary"]
