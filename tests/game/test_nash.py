"""Nash equilibria against hand-solved games and the one-shot closed form."""

import numpy as np
import pytest

from spacemarl.game.nash import equilibria
from spacemarl.game.oneshot import (mixed_move_probability, payoff_matrices, solve_one_shot,
                                    symmetric_move_probability)


def _has(eqs, x, y):
    return any(np.allclose(a, x, atol=1e-9) and np.allclose(b, y, atol=1e-9) for a, b in eqs)


def test_game_of_chicken_thesis_table_5_1():
    # costs of Table 5.1 as payoffs (maximised): swerve, straight
    A = np.array([[0.0, -1.0], [1.0, -10.0]])
    eqs = equilibria(A, A.T)
    assert len(eqs) == 3
    assert _has(eqs, [1, 0], [0, 1]) and _has(eqs, [0, 1], [1, 0])
    assert _has(eqs, [0.9, 0.1], [0.9, 0.1])  # thesis: swerve with p = 0.9


def test_matching_pennies_and_prisoners_dilemma():
    A = np.array([[1.0, -1.0], [-1.0, 1.0]])
    eqs = equilibria(A, -A)
    assert len(eqs) == 1 and _has(eqs, [0.5, 0.5], [0.5, 0.5])
    A = np.array([[3.0, 0.0], [5.0, 1.0]])
    eqs = equilibria(A, A.T)
    assert len(eqs) == 1 and _has(eqs, [0, 1], [0, 1])


def test_rock_paper_scissors_3x3():
    A = np.array([[0, -1, 1], [1, 0, -1], [-1, 1, 0]], dtype=float)
    eqs = equilibria(A, -A)
    assert len(eqs) == 1 and _has(eqs, [1 / 3] * 3, [1 / 3] * 3)


@pytest.mark.parametrize("F,G", [(1.5, 1.0), (2.0, 1.0), (4.8, 1.0), (10.0, 1.0), (20, 1)])
def test_one_shot_mixed_equilibrium_is_one_minus_g_over_f(F, G):
    eqs = solve_one_shot(1e-3, 1e-4, 1e-4, F, G)
    p = symmetric_move_probability(eqs)
    assert p == pytest.approx(mixed_move_probability(F, G), abs=1e-9)
    assert _has(eqs, [1, 0], [0, 1]) and _has(eqs, [0, 1], [1, 0])  # chicken-like pure pair


def test_one_shot_below_threshold_waits():
    eqs = solve_one_shot(1e-5, 1e-4, 1e-4, 10.0, 1.0)
    assert len(eqs) == 1 and _has(eqs, [0, 1], [0, 1])


def test_one_shot_asymmetric_thresholds():
    # only satellite 1 is above its threshold: it moves, satellite 2 waits
    eqs = solve_one_shot(1e-4, 1e-5, 1e-3, 10.0, 1.0)
    assert len(eqs) == 1 and _has(eqs, [1, 0], [0, 1])


def test_bad_inputs():
    with pytest.raises(ValueError, match="G must be"):
        payoff_matrices(1e-3, 1e-4, 1e-4, 2.0, -1.0)
    with pytest.raises(ValueError, match="theta1 must be in"):
        payoff_matrices(1e-3, 1.5, 1e-4, 2.0, 1.0)
    with pytest.raises(ValueError, match="shape"):
        equilibria(np.zeros((2, 2)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="F > G"):
        mixed_move_probability(1.0, 2.0)
