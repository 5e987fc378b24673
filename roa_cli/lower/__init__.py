"""A guaranteed lower bound R_check <= R_X from a Lyapunov-Krasovskii functional of complete
type (docs/lower.md)."""
