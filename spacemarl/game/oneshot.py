"""One-shot collision-avoidance game (thesis 5.3, SPEC 8).

Rows: satellite 1 (move, wait); columns: satellite 2 (move, wait). Payoffs (maximised):
(move, move) = (g, g), (move, wait) = (g, 0), (wait, move) = (0, g), (wait, wait) = (f1, f2)
with g = -G and f_i = -F if the wait-wait Pc exceeds theta_i, else 0.
"""

from __future__ import annotations

import numpy as np

from spacemarl.game.nash import equilibria

__all__ = ["payoff_matrices", "check_cost", "check_probability", "mixed_move_probability",
           "solve_one_shot", "symmetric_move_probability"]

MOVE, WAIT = 0, 1


def check_cost(value: float, name: str) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0:
        raise ValueError(f"{name} must be a finite cost >= 0, got {value!r}")
    return v


def check_probability(value: float, name: str) -> float:
    v = float(value)
    if not 0.0 <= v <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value!r}")
    return v


def payoff_matrices(pc_wait_wait: float, theta1: float, theta2: float, F: float, G: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Payoff matrices (A for satellite 1, B for satellite 2) of SPEC 8's one-shot game."""
    pc = check_probability(pc_wait_wait, "pc_wait_wait")
    t1, t2 = check_probability(theta1, "theta1"), check_probability(theta2, "theta2")
    F, G = check_cost(F, "F"), check_cost(G, "G")
    g = -G
    f1 = -F if pc > t1 else 0.0
    f2 = -F if pc > t2 else 0.0
    A = np.array([[g, g], [0.0, f1]])
    B = np.array([[g, 0.0], [g, f2]])
    return A, B


def solve_one_shot(pc_wait_wait: float, theta1: float, theta2: float, F: float, G: float
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """All Nash equilibria; strategies are probabilities of (move, wait)."""
    return equilibria(*payoff_matrices(pc_wait_wait, theta1, theta2, F, G))


def mixed_move_probability(F: float, G: float) -> float:
    """Closed form of the symmetric mixed equilibrium when both thresholds are exceeded:
    each satellite moves with p = 1 - G/F (requires F > G > 0)."""
    F, G = check_cost(F, "F"), check_cost(G, "G")
    if not F > G > 0:
        raise ValueError(f"the mixed equilibrium needs F > G > 0, got F={F}, G={G}")
    return 1.0 - G / F


def symmetric_move_probability(eqs: list[tuple[np.ndarray, np.ndarray]]) -> float | None:
    """Move probability of the symmetric equilibrium (same strategy for both), if any;
    the most mixed one when several are symmetric."""
    sym = [x[MOVE] for x, y in eqs if np.allclose(x, y, atol=1e-9)]
    if not sym:
        return None
    return float(max(sym, key=lambda p: min(p, 1 - p)))
