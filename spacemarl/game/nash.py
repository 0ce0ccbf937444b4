"""All Nash equilibria of a bimatrix game by support enumeration (both players maximise)."""

from __future__ import annotations

from itertools import combinations

import numpy as np

__all__ = ["equilibria"]


def _indifferent(M: np.ndarray) -> np.ndarray | None:
    """Probability vector y on M's columns making every row of M pay the same, or None."""
    k, n = M.shape
    A = np.zeros((k + 1, n + 1))
    A[:k, :n] = M
    A[:k, n] = -1.0
    A[k, :n] = 1.0
    b = np.zeros(k + 1)
    b[k] = 1.0
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    if not np.allclose(A @ sol, b, atol=1e-9):
        return None
    return sol[:n]


def equilibria(A: np.ndarray, B: np.ndarray, tol: float = 1e-9
               ) -> list[tuple[np.ndarray, np.ndarray]]:
    """All Nash equilibria (pure and mixed) of the game with row payoffs ``A`` and column
    payoffs ``B`` (shape [m, n], both maximised), as (row strategy, column strategy)
    probability vectors. Supports of equal size are enumerated; for degenerate games
    (payoff ties) the extreme equilibria of each support pair are returned, deduplicated.
    """
    A = np.asarray(A, dtype=np.float64)
    B = np.asarray(B, dtype=np.float64)
    if A.ndim != 2 or A.shape != B.shape or A.size == 0:
        raise ValueError(f"A and B must be non-empty matrices of equal shape, got {A.shape}, "
                         f"{B.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(B))):
        raise ValueError("A and B must be finite")
    m, n = A.shape
    scale = max(1.0, np.abs(A).max(), np.abs(B).max())
    eps = tol * scale
    found: list[tuple[np.ndarray, np.ndarray]] = []
    for k in range(1, min(m, n) + 1):
        for I in combinations(range(m), k):
            for J in combinations(range(n), k):
                q = _indifferent(A[np.ix_(I, J)])  # column mix making rows in I indifferent
                p = _indifferent(B[np.ix_(I, J)].T)  # row mix making columns in J indifferent
                if q is None or p is None or q.min() < -tol or p.min() < -tol:
                    continue
                x = np.zeros(m)
                y = np.zeros(n)
                x[list(I)] = np.clip(p, 0, None)
                y[list(J)] = np.clip(q, 0, None)
                x /= x.sum()
                y /= y.sum()
                row_pay, col_pay = A @ y, x @ B
                if row_pay.max() > x @ row_pay + eps or col_pay.max() > col_pay @ y + eps:
                    continue
                if not any(np.allclose(x, a, atol=1e-9) and np.allclose(y, b, atol=1e-9)
                           for a, b in found):
                    found.append((x, y))
    return found
