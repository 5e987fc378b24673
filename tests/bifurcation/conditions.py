"""Extra linear conditions for the collocation tests (the library's continuation needs only
the parameter and pseudo-arclength conditions of roa_cli.bifurcation.collocation)."""

from __future__ import annotations

import numpy as np

from roa_cli.bifurcation import collocation as co


def fixed_value(mesh: co.Mesh, n: int, state: int, value: float, phase: float = 0.0):
    """The condition z_state(phase) = value as a row of the unknowns [Z, T, p]."""
    i, u = mesh.locate(np.array([phase]))
    B = mesh.basis.values(u)
    row = np.zeros(mesh.size * n + 2)
    for j, node in enumerate(mesh.node_index[i[0]]):
        row[node * n + state] += B[0, j]
    return row, float(value)
