"""Solvers of the minimum-cost reaching problem: 'fast' (default) and 'gradient' (the paper's)."""
