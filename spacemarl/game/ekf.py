"""Extended Kalman filter for orbit determination (thesis 5.5.1), batched over filters.

Predict: state and STM integrated together (variational equations); discrete process
noise Qd = Phi Q Phi^T dt (thesis eq. 5.6); P- = Phi P Phi^T + Qd (5.7).
Update: K = P H^T (H P H^T + R)^-1 with the Joseph form of (5.11).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from spacemarl.game.orbit import ForceModel, propagate_stm
from spacemarl.game.radar import Radar

__all__ = ["EKF", "TrackingResult", "simulate_tracking", "default_q", "leo_truth_state"]


def default_q(sigma_acc_kms2: float = 1e-9) -> np.ndarray:
    """Process-noise rate Q (6x6): white acceleration of the given sigma on the velocity."""
    if sigma_acc_kms2 < 0:
        raise ValueError(f"sigma_acc_kms2 must be >= 0, got {sigma_acc_kms2}")
    Q = np.zeros((6, 6))
    Q[3:, 3:] = np.eye(3) * sigma_acc_kms2**2
    return Q


@dataclass
class EKF:
    """A batch of B filters sharing a force model and radar."""

    model: ForceModel
    radar: Radar
    x: np.ndarray  # [B, 6]
    P: np.ndarray  # [B, 6, 6]
    t: float = 0.0
    Q: np.ndarray = field(default_factory=default_q)

    def predict(self, t_new: float) -> np.ndarray:
        """Propagate to ``t_new``; returns the STM [B, 6, 6]."""
        dt = t_new - self.t
        if dt < 0:
            raise ValueError(f"EKF.predict needs t_new >= t ({t_new} < {self.t})")
        if dt == 0:
            return np.tile(np.eye(6), (self.x.shape[0], 1, 1))
        xs, Phi = propagate_stm(self.model, self.t, self.x, np.array([t_new]))
        Phi = Phi[0]
        Qd = Phi @ self.Q @ np.swapaxes(Phi, 1, 2) * dt
        self.x = xs[0]
        self.P = Phi @ self.P @ np.swapaxes(Phi, 1, 2) + Qd
        self.P = 0.5 * (self.P + np.swapaxes(self.P, 1, 2))
        self.t = t_new
        return Phi

    def update(self, y: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Measurement update with y [B, 4] taken at the filter's current time; only the
        filters where ``mask`` is True are updated."""
        if mask is not None:
            idx = np.flatnonzero(mask)
            if idx.size == 0:
                return
            sub = EKF(self.model, self.radar, self.x[idx], self.P[idx], self.t, self.Q)
            sub.update(y[idx])
            self.x[idx], self.P[idx] = sub.x, sub.P
            return
        H = self.radar.jacobian(self.t, self.x)
        Ht = np.swapaxes(H, 1, 2)
        S = H @ self.P @ Ht + self.radar.R
        K = self.P @ Ht @ np.linalg.inv(S)
        nu = y - self.radar.measure(self.t, self.x)
        nu[:, 1] = (nu[:, 1] + np.pi) % (2 * np.pi) - np.pi
        self.x = self.x + np.einsum("bij,bj->bi", K, nu)
        IKH = np.eye(6) - K @ H
        self.P = IKH @ self.P @ np.swapaxes(IKH, 1, 2) + K @ self.radar.R @ np.swapaxes(K, 1, 2)


@dataclass
class TrackingResult:
    """Epoch-by-epoch record of a tracking simulation (B Monte Carlo runs)."""

    times: np.ndarray  # [K]
    measured: np.ndarray  # [K] bool: a radar update happened at this epoch
    truth: np.ndarray  # [K, B, 6]
    estimate: np.ndarray  # [K, B, 6]
    P: np.ndarray  # [K, B, 6, 6]

    def nees(self) -> np.ndarray:
        """Normalised estimation error squared [K, B]."""
        e = self.truth - self.estimate
        return np.einsum("kbi,kbi->kb", e, np.linalg.solve(self.P, e[..., None])[..., 0])


def leo_truth_state() -> np.ndarray:
    """The simulated satellite of table5_6: a = 7200 km, e = 0.001, i = 60 deg."""
    from spacemarl.game.orbit import coe_to_rv

    r, v = coe_to_rv(7200.0, 0.001, np.radians(60.0), np.radians(250.0), 0.0, 0.0)
    return np.concatenate([r, v])


def simulate_tracking(x_truth0: np.ndarray, P0: np.ndarray, duration_s: float,
                      model: ForceModel | None = None, radar: Radar | None = None,
                      Q: np.ndarray | None = None, dt_meas: float = 30.0, n_runs: int = 1,
                      seed: int = 0, extra_times: np.ndarray | None = None) -> TrackingResult:
    """Track ``n_runs`` realisations of one satellite (``x_truth0`` [6]) or of each of S
    satellites (``x_truth0`` [S, 6]; runs ordered satellite-major) with the radar.

    Truth and filter use ``model``; each truth run starts at its ``x_truth0`` and receives
    discrete process noise drawn from Qd (so the filter model is statistically exact); each
    filter starts from a draw of N(truth, P0). Epochs: every ``dt_meas`` s while a nominal
    truth is above the elevation mask (updates of that satellite's filters), plus
    ``extra_times`` and the end (predict only).
    """
    if duration_s <= 0 or dt_meas <= 0:
        raise ValueError("duration_s and dt_meas must be > 0")
    if n_runs < 1:
        raise ValueError(f"n_runs must be >= 1, got {n_runs}")
    model = model or ForceModel("j2", drag=True)
    radar = radar or Radar(theta0=model.theta0)
    Q = default_q() if Q is None else np.asarray(Q, dtype=np.float64)
    rng = np.random.default_rng(seed)
    lam, U = np.linalg.eigh(0.5 * (Q + Q.T))
    if lam.min() < -1e-12 * max(lam.max(), 1e-300):
        raise ValueError("Q must be symmetric positive semi-definite")
    sqrtQ = U * np.sqrt(np.clip(lam, 0, None))
    x_truth0 = np.asarray(x_truth0, dtype=np.float64)
    single = x_truth0.ndim == 1
    sats = np.atleast_2d(x_truth0)
    S = sats.shape[0]
    B = S * n_runs
    L = np.linalg.cholesky(P0 + 1e-30 * np.eye(6))
    truth = np.repeat(sats, n_runs, axis=0)
    est = truth + (L @ rng.normal(size=(B, 6, 1)))[..., 0]
    grid = np.arange(dt_meas, duration_s + 1e-9, dt_meas)
    nominal = propagate_stm(model, 0.0, sats, grid, rtol=1e-9, atol=1e-9, stm=False)[0]
    vis = radar.visible(grid[:, None], nominal)  # [G, S]
    extra = np.asarray(extra_times if extra_times is not None else [], dtype=float)
    extra = extra[(extra > 0) & (extra <= duration_s)]
    meas_t = grid[vis.any(1)]
    epochs = np.unique(np.concatenate([meas_t, extra, [duration_s]]))
    seen = np.zeros((epochs.size, S), dtype=bool)
    seen[np.isin(epochs, grid)] = vis[np.isin(grid, epochs)]
    # one batched propagation carries truths and filters together
    both = EKF(model, radar, np.concatenate([truth, est]), np.tile(P0, (2 * B, 1, 1)), 0.0, Q)
    T, X, Ps = [truth.copy()], [est.copy()], [both.P[B:].copy()]
    t = 0.0
    for t_next, s in zip(epochs, seen):
        Phi = both.predict(float(t_next))
        # truth process noise w = sqrt(dt) Phi Q^(1/2) n has covariance Qd = Phi Q Phi^T dt
        w = np.sqrt(t_next - t) * Phi[:B] @ (sqrtQ @ rng.normal(size=(B, 6, 1)))
        both.x[:B] += w[..., 0]
        t = float(t_next)
        if s.any():
            mask = np.repeat(s, n_runs)
            filt = EKF(model, radar, both.x[B:], both.P[B:], t, Q)
            filt.update(radar.sample(t, both.x[:B], rng), mask)
            both.x[B:], both.P[B:] = filt.x, filt.P
        T.append(both.x[:B].copy())
        X.append(both.x[B:].copy())
        Ps.append(both.P[B:].copy())
    seen = np.concatenate([np.zeros((1, S), dtype=bool), seen])
    return TrackingResult(np.concatenate([[0.0], epochs]), seen[:, 0] if single else seen,
                          np.array(T), np.array(X), np.array(Ps))
