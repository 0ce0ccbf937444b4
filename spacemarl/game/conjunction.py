"""A simulated LEO conjunction whose per-round Pc comes from EKF-tracked covariances.

Both satellites are tracked by the Haystack radar from t = 0 (filters start from
N(truth, P0)); at each decision round t_k the filter covariance is propagated to the TCA
with the STM (plus the thesis's discrete process noise), the two position covariances are
combined and projected on the encounter plane, and the Foster Pc is evaluated for the
nominal miss plus 0, 1 or 2 manoeuvres of ``delta_miss_km`` each.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from spacemarl.game.ekf import default_q, leo_truth_state, simulate_tracking
from spacemarl.game.orbit import ForceModel, check_times, propagate_stm
from spacemarl.game.pc import encounter_plane, pc_foster_encounter

__all__ = ["ConjunctionScenario", "round_times", "pc_table"]


@dataclass(frozen=True)
class ConjunctionScenario:
    """Geometry, tracking and hard-body settings (km, s)."""

    t_tca: float = 10 * 3600.0
    miss_km: float = 0.01  # inside the hard-body radius: a collision course
    hbr_km: float = 0.02
    delta_miss_km: float = 2.0
    crossing_deg: float = 60.0
    sigma_pos0_km: float = 0.1
    sigma_vel0_kms: float = 1e-4
    sigma_acc_kms2: float = 1e-9
    gravity: str | tuple = "j2"
    drag: bool = True
    seed: int = 0
    model: ForceModel = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for k in ("t_tca", "hbr_km", "sigma_pos0_km", "sigma_vel0_kms"):
            if not getattr(self, k) > 0:
                raise ValueError(f"{k} must be > 0, got {getattr(self, k)}")
        for k in ("miss_km", "delta_miss_km", "sigma_acc_kms2"):
            if not getattr(self, k) >= 0:
                raise ValueError(f"{k} must be >= 0, got {getattr(self, k)}")
        object.__setattr__(self, "model", ForceModel(self.gravity, drag=self.drag))

    @property
    def P0(self) -> np.ndarray:
        return np.diag([self.sigma_pos0_km**2] * 3 + [self.sigma_vel0_kms**2] * 3)

    def initial_states(self) -> tuple[np.ndarray, np.ndarray]:
        """True states of both satellites at t = 0, built so that they meet at t_tca with
        a radial miss of ``miss_km`` and the given crossing angle."""
        return _initial_states(self)

    def _build_initial_states(self) -> tuple[np.ndarray, np.ndarray]:
        x1 = leo_truth_state()
        xt = propagate_stm(self.model, 0.0, x1[None], np.array([self.t_tca]), rtol=1e-11,
                           atol=1e-11, stm=False)[0][0, 0]
        r, v = xt[:3], xt[3:]
        u = r / np.linalg.norm(r)
        a = np.radians(self.crossing_deg)
        # rotate v about the radial direction (Rodrigues); v is ~perpendicular to u
        v2 = v * np.cos(a) + np.cross(u, v) * np.sin(a) + u * (u @ v) * (1 - np.cos(a))
        x2t = np.concatenate([r + self.miss_km * u, v2])
        x2 = propagate_stm(self.model, self.t_tca, x2t[None], np.array([0.0]), rtol=1e-11,
                           atol=1e-11, stm=False)[0][0, 0]
        return x1, x2


@lru_cache(maxsize=32)
def _initial_states(sc: ConjunctionScenario) -> tuple[np.ndarray, np.ndarray]:
    return sc._build_initial_states()


def round_times(n: int, dt_s: float, t_tca: float) -> np.ndarray:
    """Decision times t_k = t_tca - (n - k + 1) dt, k = 1..n."""
    if not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (number of rounds) must be an integer >= 1, got {n!r}")
    if not dt_s > 0:
        raise ValueError(f"dt_s (round interval) must be > 0, got {dt_s}")
    t = t_tca - (n - np.arange(1, n + 1) + 1) * dt_s
    if t[0] <= 0:
        raise ValueError(f"rounds start before tracking does: n * dt_s = {n * dt_s} s >= "
                         f"t_tca = {t_tca} s")
    return check_times(t, "round times")


def _tca_covariances(sc: ConjunctionScenario, x0: np.ndarray, times: np.ndarray
                     ) -> np.ndarray:
    """Filter covariance of each satellite (x0 [S, 6]) at each round, propagated to the
    TCA: [S, n, 6, 6]."""
    Q = default_q(sc.sigma_acc_kms2)
    res = simulate_tracking(x0, sc.P0, float(times[-1]), model=sc.model, Q=Q, n_runs=1,
                            seed=sc.seed, extra_times=times)
    idx = np.searchsorted(res.times, times)
    P = np.swapaxes(res.P[idx], 0, 1)  # [S, n, 6, 6]
    x1 = res.estimate[idx[0]]  # [S, 6] at the first round
    # Phi(t_j, t_1) along the estimates at t_1, for all later rounds and the TCA
    tail = np.concatenate([times[1:], [sc.t_tca]])
    _, Phi = propagate_stm(sc.model, float(times[0]), x1, tail)
    Phi = np.concatenate([np.tile(np.eye(6), (1, x1.shape[0], 1, 1)), Phi])  # [n + 1, S, 6, 6]
    Phi = np.swapaxes(Phi, 0, 1)
    to_tca = Phi[:, -1:] @ np.linalg.inv(Phi[:, :-1])  # Phi(TCA, t_k): [S, n, 6, 6]
    dt = (sc.t_tca - times)[None, :, None, None]
    tT = np.swapaxes(to_tca, -1, -2)
    Pt = to_tca @ P @ tT + to_tca @ Q @ tT * dt
    return 0.5 * (Pt + np.swapaxes(Pt, -1, -2))


def pc_table(sc: ConjunctionScenario, n: int, dt_s: float) -> dict:
    """Pc[t, k] (k = 0, 1, 2 manoeuvres) for the n rounds, with diagnostics."""
    times = round_times(n, dt_s, sc.t_tca)
    x1, x2 = sc.initial_states()
    P1, P2 = _tca_covariances(sc, np.stack([x1, x2]), times)
    xt = propagate_stm(sc.model, 0.0, np.stack([x1, x2]), np.array([sc.t_tca]), rtol=1e-11,
                       atol=1e-11, stm=False)[0][0]
    miss = np.empty((n, 2))
    cov = np.empty((n, 2, 2))
    for k in range(n):
        miss[k], cov[k] = encounter_plane(xt[0, :3], xt[0, 3:], P1[k][:3, :3], xt[1, :3],
                                          xt[1, 3:], P2[k][:3, :3])
    d = miss[:, :1] + sc.delta_miss_km * np.arange(3)[None, :]  # [n, 3]
    m = np.stack([d, np.zeros_like(d)], -1)
    pc = pc_foster_encounter(m, cov[:, None], sc.hbr_km)
    return {"times": times, "pc": np.atleast_2d(pc), "cov": cov, "miss_km": miss[:, 0],
            "sigma_tca_km": np.sqrt(np.linalg.eigvalsh(cov))}
