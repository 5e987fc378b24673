"""A guaranteed lower bound R_check <= R_X from a Lyapunov-Krasovskii functional of complete
type (issue 22, docs/lower.md)."""
