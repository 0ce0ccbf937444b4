"""Repeated n-round collision-avoidance game (thesis 5.5, SPEC 8).

Rounds t = 1..n precede the TCA (round T = n + 1). Each satellite manoeuvres at most once;
a manoeuvre adds ``delta_miss`` to the encounter-plane miss distance. Per round, the EKF
covariances (as known at that round, propagated to TCA) give Pc[t, k] for k = 0, 1, 2
manoeuvres made so far. Stage payoff of satellite i at round t after the round's actions
leave k manoeuvres in total:

    -G_t a_i  - F [Pc[t, k] > theta_i[t]],   G_t = G_max / kappa^(n - t),
                                             theta_i[t] = theta0_i exp(-beta (t - 1)),

and the game payoff is the sum over rounds (thesis eq. 5.30). The exact solver is backward
induction over (round, who has manoeuvred): 4 states per round, linear in n. Every stage
game is solved for all its Nash equilibria and one is selected by ``rule``:
"row" (best for satellite 1, the one we advise), "column", or "utilitarian" (max sum);
ties go to the earlier equilibrium in support-enumeration order (pure before mixed).
``solve_brute_force`` re-solves the full history tree (no state aggregation, payoffs summed
along each path) for small n.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spacemarl.game.nash import equilibria
from spacemarl.game.oneshot import check_cost, check_probability

__all__ = ["GameParams", "RepeatedSolution", "solve_exact", "solve_brute_force",
           "stage_payoffs", "describe", "RULES"]

RULES = ("row", "column", "utilitarian")


@dataclass(frozen=True)
class GameParams:
    """Costs and thresholds of the repeated game (SPEC 8)."""

    G_max: float = 1.0
    kappa: float = 1.5
    F: float = 2.0
    theta0: tuple[float, float] = (1e-4, 1e-4)
    beta: float = 0.5

    def __post_init__(self) -> None:
        check_cost(self.G_max, "G_max")
        check_cost(self.F, "F")
        if not np.isfinite(self.kappa) or self.kappa < 1:
            raise ValueError(f"kappa must be >= 1, got {self.kappa}")
        if len(self.theta0) != 2:
            raise ValueError(f"theta0 must be a pair (satellite 1, satellite 2), got {self.theta0}")
        for i, th in enumerate(self.theta0):
            check_probability(th, f"theta0[{i}]")
        if not np.isfinite(self.beta) or self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")

    def G(self, t: int, n: int) -> float:
        return self.G_max / self.kappa ** (n - t)

    def theta(self, i: int, t: int) -> float:
        return self.theta0[i] * np.exp(-self.beta * (t - 1))


def _check_pc(pc: np.ndarray) -> np.ndarray:
    pc = np.asarray(pc, dtype=np.float64)
    if pc.ndim != 2 or pc.shape[1] != 3 or pc.shape[0] < 1:
        raise ValueError(f"pc must have shape [n >= 1, 3] (Pc after 0, 1, 2 manoeuvres), "
                         f"got {pc.shape}")
    if np.any(~np.isfinite(pc)) or np.any(pc < 0) or np.any(pc > 1):
        raise ValueError("pc values must be probabilities in [0, 1]")
    return pc


def stage_payoffs(pc: np.ndarray, params: GameParams, t: int, a1: int, a2: int, k: int
                  ) -> tuple[float, float]:
    """Stage payoffs at round t (1-based) for actions a_i (1 = move) leaving k manoeuvres."""
    n = pc.shape[0]
    G = params.G(t, n)
    risk = [params.F if pc[t - 1, k] > params.theta(i, t) else 0.0 for i in range(2)]
    return -G * a1 - risk[0], -G * a2 - risk[1]


def _select(eqs, A, B, rule: str):
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    best, best_key = None, None
    for n_, (x, y) in enumerate(eqs):
        u1, u2 = x @ A @ y, x @ B @ y
        key = {"row": (u1, u2), "column": (u2, u1), "utilitarian": (u1 + u2, u1)}[rule]
        key = tuple(round(v, 12) for v in key)
        if best_key is None or key > best_key:
            best, best_key = (x, y), key
    return best


def _actions(moved: int) -> list[int]:
    return [0] if moved else [1, 0]  # index 0 of a strategy vector = first listed action


@dataclass
class RepeatedSolution:
    """Values and policy of the selected subgame-perfect equilibrium."""

    n: int
    value: tuple[float, float]  # expected payoffs from round 1, state (0, 0)
    policy: dict  # (t, m1, m2) -> (actions1, x, actions2, y)
    outcome: dict  # (tau1, tau2) -> probability; tau = round of the manoeuvre or None
    node_policies: dict | None = None  # brute force only: every tree node's choice

    def move_probability(self, i: int) -> float:
        return sum(p for taus, p in self.outcome.items() if taus[i] is not None)


def _stage_game(pc, params, t, m1, m2, cont, rule):
    acts1, acts2 = _actions(m1), _actions(m2)
    A = np.zeros((len(acts1), len(acts2)))
    B = np.zeros_like(A)
    for i, a1 in enumerate(acts1):
        for j, a2 in enumerate(acts2):
            n1, n2 = m1 | a1, m2 | a2
            s1, s2 = stage_payoffs(pc, params, t, a1, a2, n1 + n2)
            c1, c2 = cont(a1, a2)
            A[i, j], B[i, j] = s1 + c1, s2 + c2
    x, y = _select(equilibria(A, B), A, B, rule)
    return acts1, x, acts2, y, float(x @ A @ y), float(x @ B @ y)


def solve_exact(pc: np.ndarray, params: GameParams = GameParams(), rule: str = "row"
                ) -> RepeatedSolution:
    """Backward induction over (round, m1, m2); ``pc`` is [n, 3]."""
    pc = _check_pc(pc)
    n = pc.shape[0]
    V = {(m1, m2): (0.0, 0.0) for m1 in (0, 1) for m2 in (0, 1)}
    policy = {}
    for t in range(n, 0, -1):
        newV = {}
        for m1 in (0, 1):
            for m2 in (0, 1):
                def cont(a1, a2, m1=m1, m2=m2):
                    return V[(m1 | a1, m2 | a2)]
                a1s, x, a2s, y, v1, v2 = _stage_game(pc, params, t, m1, m2, cont, rule)
                policy[(t, m1, m2)] = (a1s, x, a2s, y)
                newV[(m1, m2)] = (v1, v2)
        V = newV
    return RepeatedSolution(n, V[(0, 0)], policy, _outcome(policy, n))


def _outcome(policy, n) -> dict:
    dist = {(None, None): 1.0}
    for t in range(1, n + 1):
        new: dict = {}
        for (t1, t2), p in dist.items():
            m1, m2 = int(t1 is not None), int(t2 is not None)
            a1s, x, a2s, y = policy[(t, m1, m2)]
            for i, a1 in enumerate(a1s):
                for j, a2 in enumerate(a2s):
                    q = p * x[i] * y[j]
                    if q <= 1e-12:
                        continue
                    key = (t1 if not a1 else t, t2 if not a2 else t)
                    new[key] = new.get(key, 0.0) + q
        dist = new
    return dict(sorted(dist.items(), key=lambda kv: -kv[1]))


def solve_brute_force(pc: np.ndarray, params: GameParams = GameParams(), rule: str = "row",
                      max_n: int = 6) -> RepeatedSolution:
    """Solve the full tree of joint-action histories (exponential; n <= ``max_n``).

    Leaves carry the sum of stage payoffs along their path; every inner node solves its
    stage game on the children's equilibrium values."""
    pc = _check_pc(pc)
    n = pc.shape[0]
    if n > max_n:
        raise ValueError(f"brute force is exponential; n must be <= {max_n}, got {n}")
    policy: dict = {}

    def path_total(hist):
        tot1 = tot2 = 0.0
        moved = [0, 0]
        for t, (a1, a2) in enumerate(hist, 1):
            moved = [moved[0] | a1, moved[1] | a2]
            s1, s2 = stage_payoffs(pc, params, t, a1, a2, sum(moved))
            tot1, tot2 = tot1 + s1, tot2 + s2
        return tot1, tot2

    def node(hist):
        t = len(hist) + 1
        if t > n:
            return path_total(hist)
        m1 = int(any(a for a, _ in hist))
        m2 = int(any(b for _, b in hist))
        acts1, acts2 = _actions(m1), _actions(m2)
        A = np.zeros((len(acts1), len(acts2)))
        B = np.zeros_like(A)
        for i, a1 in enumerate(acts1):
            for j, a2 in enumerate(acts2):
                A[i, j], B[i, j] = node(hist + ((a1, a2),))
        x, y = _select(equilibria(A, B), A, B, rule)
        policy.setdefault((t, m1, m2), []).append((acts1, x, acts2, y))
        return float(x @ A @ y), float(x @ B @ y)

    value = node(())
    # the policy at a (t, m1, m2) node is the same on every path when the game is Markov
    flat = {k: v[0] for k, v in policy.items()}
    return RepeatedSolution(n, value, flat, _outcome(flat, n), policy)


def describe(sol: RepeatedSolution) -> str:
    """Recommended strategy for satellite 1, in the thesis's wording where it applies."""
    (t1, t2), p = next(iter(sol.outcome.items()))
    if t1 is None and t2 is not None:
        text = f"Force opponent to maneuver (opponent moves at step {t2})"
    elif t1 is None:
        text = "Never maneuver"
    elif t1 == 1:
        text = "Move at first instance"
    else:
        text = f"Maneuver at time step {t1}"
    if t1 is not None and t2 is not None:
        text += f" (opponent also moves at step {t2})"
    if p < 1 - 1e-9:
        text += f" [p = {p:.2f}; mixed equilibrium]"
    return text
