"""The layout names and fixed sizes of the result groups: written by their owners
(roa_cli.sweep, roa_cli.store.bifurcation) and checked on open by roa_cli.store.schema, which
imports them from here so that the checker does not import the writers (they import it)."""

#: /sweep (docs/report.md)
SWEEP_LAYOUT = "roa-sweep/1"
#: statuses of a sweep value
SWEEP_STATUSES = ("bounded", "no bound found", "unstable", "failed", "pending")

#: /bifurcation (docs/bifurcation.md)
BIFURCATION_LAYOUT = "roa-bifurcation/1"
#: roots kept per branch point (the rightmost ones)
BRANCH_ROOTS = 8
#: phases per stored profile: along the branches, at the target
BRANCH_PROFILE_SAMPLES = 128
TARGET_PROFILE_SAMPLES = 512
#: multipliers kept: per branch point, per orbit at the target
BRANCH_MULTIPLIERS = 8
TARGET_MULTIPLIERS = 16
