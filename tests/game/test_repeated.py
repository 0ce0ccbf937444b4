"""Repeated game: exact backward induction against the brute-force history tree."""

import numpy as np
import pytest

from spacemarl.game.oneshot import solve_one_shot
from spacemarl.game.repeated import (RULES, GameParams, describe, solve_brute_force,
                                     solve_exact)


def _random_game(rng, n):
    pc0 = 10 ** rng.uniform(-6, -2, n)
    pc = np.stack([pc0, pc0 * 10 ** rng.uniform(-4, 0, n), pc0 * 1e-6], 1)
    params = GameParams(G_max=rng.uniform(0.5, 2), kappa=rng.uniform(1, 3),
                        F=rng.uniform(0.5, 5), theta0=tuple(10 ** rng.uniform(-5, -2, 2)),
                        beta=rng.uniform(0, 1))
    return pc, params


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_exact_agrees_with_brute_force(n):
    rng = np.random.default_rng(n)
    for _ in range(6):
        pc, params = _random_game(rng, n)
        for rule in RULES:
            ex = solve_exact(pc, params, rule)
            bf = solve_brute_force(pc, params, rule)
            np.testing.assert_allclose(ex.value, bf.value, atol=1e-9)
            assert ex.outcome.keys() == bf.outcome.keys()
            for k in ex.outcome:
                assert ex.outcome[k] == pytest.approx(bf.outcome[k], abs=1e-9)
            # the tree never needs more than the (round, who moved) state
            for key, choices in bf.node_policies.items():
                for a1, x, a2, y in choices:
                    np.testing.assert_allclose(x, ex.policy[key][1], atol=1e-9)
                    np.testing.assert_allclose(y, ex.policy[key][3], atol=1e-9)


def test_one_round_is_the_one_shot_game():
    pc = np.array([[1e-3, 1e-8, 1e-9]])
    params = GameParams(G_max=1.0, F=2.0, theta0=(1e-4, 1e-4))
    eqs = solve_one_shot(1e-3, 1e-4, 1e-4, 2.0, 1.0)
    for rule in RULES:
        sol = solve_exact(pc, params, rule)
        _, x, _, y = sol.policy[(1, 0, 0)]
        assert any(np.allclose(x, a) and np.allclose(y, b) for a, b in eqs)
    # satellite 1's favourite equilibrium: it waits and the other moves
    assert describe(solve_exact(pc, params, "row")).startswith("Force opponent")
    assert describe(solve_exact(pc, params, "column")).startswith("Move at first")


def test_rising_risk_makes_the_early_move_pay():
    # Pc exceeds the (shrinking) threshold only from round 2; moving in round 1 is
    # cheaper than the risk cost of waiting (G_1 < F), so someone moves in round 1 or 2
    pc = np.array([[5e-5, 0, 0], [5e-5, 0, 0], [5e-5, 0, 0]])
    params = GameParams(G_max=1.0, kappa=2.0, F=2.0, theta0=(1e-4, 1e-4), beta=1.0)
    sol = solve_exact(pc, params, "utilitarian")
    (t1, t2), p = next(iter(sol.outcome.items()))
    assert p == pytest.approx(1.0)
    assert {t1, t2} - {None} == {1}


def test_thirty_rounds_are_fast_and_valid():
    rng = np.random.default_rng(0)
    pc, params = _random_game(rng, 30)
    sol = solve_exact(pc, params)
    assert sum(sol.outcome.values()) == pytest.approx(1.0)


def test_bad_inputs():
    with pytest.raises(ValueError, match="G_max"):
        GameParams(G_max=-1.0)
    with pytest.raises(ValueError, match=r"theta0\[1\]"):
        GameParams(theta0=(1e-4, 2.0))
    with pytest.raises(ValueError, match="shape"):
        solve_exact(np.zeros((0, 3)))
    with pytest.raises(ValueError, match="rule"):
        solve_exact(np.zeros((2, 3)), rule="best")
    with pytest.raises(ValueError, match="n must be <="):
        solve_brute_force(np.zeros((9, 3)))
