"""Cowell orbit propagation: two-body, J2 or EGM96 harmonics, exponential drag.

Frame: inertial, with the Earth rotating uniformly about z at OMEGA_EARTH; Earth-fixed
axes coincide with the inertial ones at t = 0 unless ``theta0`` (rad) is given. Units:
km, km/s, s. Drag uses v_rel = v - omega_E x r and the Vallado (2013) Table 8-4 density.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_ivp

from spacemarl.game.atmosphere import density_and_scale_height, geodetic_altitude
from spacemarl.game.constants import J2_EARTH, MU_EARTH, OMEGA_EARTH, R_EARTH
from spacemarl.game.gravity import accel_harmonics, accel_j2, accel_two_body, load_egm96

__all__ = ["ForceModel", "propagate", "propagate_stm", "rv_to_coe", "coe_to_rv",
           "check_times", "earth_rotation"]

GravitySpec = str | tuple[int, int]


def check_times(times_s: np.ndarray, name: str = "times_s") -> np.ndarray:
    """Return times as a float array; raise unless 1-D, finite and strictly increasing."""
    t = np.asarray(times_s, dtype=np.float64)
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"{name} must be a non-empty 1-D array, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"{name} must be finite")
    if np.any(np.diff(t) <= 0):
        i = int(np.argmax(np.diff(t) <= 0))
        raise ValueError(f"{name} must be strictly increasing; {name}[{i + 1}]={t[i + 1]} "
                         f"<= {name}[{i}]={t[i]}")
    return t


def earth_rotation(t: np.ndarray | float, theta0: float = 0.0) -> np.ndarray:
    """Inertial-to-Earth-fixed rotation matrices R3(theta0 + omega t), shape [..., 3, 3]."""
    th = theta0 + OMEGA_EARTH * np.asarray(t, dtype=np.float64)
    c, s = np.cos(th), np.sin(th)
    z, o = np.zeros_like(th), np.ones_like(th)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


@dataclass
class ForceModel:
    """Accelerations on a satellite (km/s^2). ``gravity`` is "two_body", "j2" or
    (degree, order) of EGM96; drag uses B = cd * area / mass (m^2/kg)."""

    gravity: GravitySpec = "two_body"
    drag: bool = False
    mass: float = 25.0
    area: float = 0.5
    cd: float = 2.0
    theta0: float = 0.0
    _CS: tuple | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        g = self.gravity
        if isinstance(g, str):
            if g not in ("two_body", "j2"):
                raise ValueError(f"gravity must be 'two_body', 'j2' or (degree, order); got {g!r}")
        elif isinstance(g, (tuple, list)) and len(g) == 2:
            self._CS = load_egm96(int(g[0]), int(g[1]))
            self.gravity = (int(g[0]), int(g[1]))
        else:
            raise ValueError(f"gravity must be 'two_body', 'j2' or (degree, order); got {g!r}")
        for name in ("mass", "area", "cd"):
            val = getattr(self, name)
            if not np.isfinite(val) or val <= 0:
                raise ValueError(f"{name} must be > 0, got {val!r}")

    @property
    def ballistic(self) -> float:
        """B = cd A / m in m^2/kg."""
        return self.cd * self.area / self.mass

    def gravity_accel(self, t: np.ndarray, r: np.ndarray) -> np.ndarray:
        if self.gravity == "two_body":
            return accel_two_body(r)
        if self.gravity == "j2":
            return accel_j2(r)
        Rm = earth_rotation(t, self.theta0)  # [..., 3, 3]
        r_f = np.einsum("...ij,...j->...i", Rm, r)
        a_f = accel_harmonics(r_f, *self._CS)
        return np.einsum("...ji,...j->...i", Rm, a_f)

    def _drag_terms(self, t: np.ndarray, r: np.ndarray, v: np.ndarray):
        v_rel = v.copy()
        v_rel[..., 0] += OMEGA_EARTH * r[..., 1]  # v - omega_E z x r
        v_rel[..., 1] -= OMEGA_EARTH * r[..., 0]
        th = self.theta0 + OMEGA_EARTH * t
        c, s = np.cos(th), np.sin(th)
        r_f = np.stack([c * r[..., 0] + s * r[..., 1], -s * r[..., 0] + c * r[..., 1],
                        r[..., 2]], -1)
        rho, H = density_and_scale_height(geodetic_altitude(r_f))  # kg/m^3, km
        speed = np.sqrt(np.sum(v_rel * v_rel, -1))
        return v_rel, rho, H, speed

    def drag_accel(self, t: np.ndarray, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        v_rel, rho, _, speed = self._drag_terms(t, r, v)
        return -0.5e3 * self.ballistic * (rho * speed)[..., None] * v_rel  # km/s^2

    def accel(self, t: np.ndarray | float, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        t = np.broadcast_to(np.asarray(t, dtype=np.float64), r.shape[:-1])
        a = self.gravity_accel(t, r)
        if self.drag:
            a = a + self.drag_accel(t, r, v)
        return a

    def accel_and_jacobian(self, t: float, r: np.ndarray, v: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Acceleration [B, 3] and its Jacobian [B, 3, 6] (see ``jacobian``)."""
        if isinstance(self.gravity, tuple):
            return self.accel(t, r, v), self.jacobian_fd(t, r, v)
        J, drag = self._jacobian(t, r, v)
        a = self.gravity_accel(np.broadcast_to(t, r.shape[:-1]), r)
        if drag is not None:
            a = a + drag
        return a, J

    def jacobian(self, t: float, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """d(accel)/d(r, v) ``[B, 3, 6]``: analytic for two-body/J2 and drag (density
        gradient taken along r with the band's scale height), else central differences."""
        if isinstance(self.gravity, tuple):
            return self.jacobian_fd(t, r, v)
        return self._jacobian(t, r, v)[0]

    def _jacobian(self, t: float, r: np.ndarray, v: np.ndarray):
        B = r.shape[0]
        drag = None
        J = np.zeros((B, 3, 6))
        rn2 = np.sum(r * r, -1)
        rn = np.sqrt(rn2)
        I3 = np.eye(3)
        rr = r[:, :, None] * r[:, None, :]
        J[:, :, :3] = -MU_EARTH / rn[:, None, None] ** 3 * (I3 - 3 * rr / rn2[:, None, None])
        if self.gravity == "j2":
            k = -1.5 * J2_EARTH * MU_EARTH * R_EARTH**2
            z = r[:, 2]
            c = np.array([1.0, 1.0, 3.0])
            q = c[None, :] - 5 * (z * z / rn2)[:, None]  # [B, 3]
            r5, r7, r9 = rn**-5, rn**-7, rn**-9
            G = (I3[None] * (r5[:, None] * q)[:, :, None]
                 - 5 * rr * (r7[:, None] * q)[:, :, None]
                 + 10 * rr * (z * z * r9)[:, None, None])
            G[:, :, 2] -= 10 * r * (z * r7)[:, None]
            J[:, :, :3] += k * G
        if self.drag:
            w, rho, H, speed = self._drag_terms(t, r, v)
            cb = 0.5e3 * self.ballistic
            Dv = -cb * rho[:, None, None] * (speed[:, None, None] * I3
                                             + w[:, :, None] * w[:, None, :] / speed[:, None, None])
            S = np.array([[0.0, -OMEGA_EARTH, 0.0], [OMEGA_EARTH, 0.0, 0.0], [0.0, 0.0, 0.0]])
            drho = -(rho / H)[:, None] * r / rn[:, None]  # d rho / d r, per km
            a_over_rho = -cb * speed[:, None] * w
            J[:, :, :3] += -Dv @ S + a_over_rho[:, :, None] * drho[:, None, :]
            J[:, :, 3:] = Dv
            drag = a_over_rho * rho[:, None]
        return J, drag

    def jacobian_fd(self, t: float, r: np.ndarray, v: np.ndarray, h_r: float = 1e-3,
                    h_v: float = 1e-6) -> np.ndarray:
        """d(accel)/d(r, v) ``[B, 3, 6]`` by central differences (batched)."""
        B = r.shape[0]
        E = np.eye(3)
        rr = np.concatenate([r[:, None] + h_r * E, r[:, None] - h_r * E,
                             np.repeat(r[:, None], 6, 1)], 1)
        vv = np.concatenate([np.repeat(v[:, None], 6, 1), v[:, None] + h_v * E,
                             v[:, None] - h_v * E], 1)
        if not self.drag:
            a = self.accel(t, rr[:, :6], vv[:, :6])
            J = np.zeros((B, 3, 6))
            J[:, :, :3] = np.swapaxes((a[:, :3] - a[:, 3:6]) / (2 * h_r), 1, 2)
            return J
        a = self.accel(t, rr, vv)
        Jr = (a[:, :3] - a[:, 3:6]) / (2 * h_r)
        Jv = (a[:, 6:9] - a[:, 9:12]) / (2 * h_v)
        return np.concatenate([np.swapaxes(Jr, 1, 2), np.swapaxes(Jv, 1, 2)], 2)


def _solve(fun, t0: float, y0: np.ndarray, times: np.ndarray, rtol: float, atol: float,
           first_step: float = 30.0) -> np.ndarray:
    """Integrate from t0 to each of ``times`` (either side of t0); returns [T, n]."""
    out = np.empty((times.size, y0.size))
    for mask in (times >= t0, times < t0):
        ts = times[mask]
        if ts.size == 0:
            continue
        order = np.argsort(np.abs(ts - t0))
        span = (t0, ts[order[-1]])
        if span[1] == t0:
            out[mask] = y0
            continue
        sol = solve_ivp(fun, span, y0, method="DOP853", t_eval=ts[order], rtol=rtol,
                        atol=atol, first_step=min(abs(span[1] - t0), first_step))
        if not sol.success:
            raise RuntimeError(f"orbit integration failed: {sol.message}")
        res = np.empty((ts.size, y0.size))
        res[order] = sol.y.T
        out[mask] = res
    return out


def propagate(r0_km, v0_kms, times_s, gravity: GravitySpec = "two_body", drag: bool = False,
              mass: float = 25.0, area: float = 0.5, cd: float = 2.0, theta0: float = 0.0,
              t0: float = 0.0, rtol: float = 1e-12, atol: float = 1e-12
              ) -> tuple[np.ndarray, np.ndarray]:
    """Propagate the state (r0, v0) given at ``t0`` to ``times_s`` (strictly increasing,
    either side of t0). ``r0_km``/``v0_kms`` may be [3] or a batch [B, 3]. Returns
    positions and velocities [T, 3] (or [T, B, 3])."""
    r0 = np.asarray(r0_km, dtype=np.float64)
    v0 = np.asarray(v0_kms, dtype=np.float64)
    if r0.shape[-1:] != (3,) or r0.shape != v0.shape or r0.ndim > 2:
        raise ValueError(f"r0_km and v0_kms must both be [3] or [B, 3]; got {r0.shape}, "
                         f"{v0.shape}")
    if np.any(np.linalg.norm(r0, axis=-1) <= 0):
        raise ValueError("r0_km must be non-zero")
    times = check_times(times_s)
    model = ForceModel(gravity, drag, mass, area, cd, theta0)
    shape = r0.shape

    def f(t, y):
        s = y.reshape(-1, 6)
        return np.concatenate([s[:, 3:], model.accel(t, s[:, :3], s[:, 3:])], 1).ravel()

    y0 = np.concatenate([r0.reshape(-1, 3), v0.reshape(-1, 3)], 1).ravel()
    Y = _solve(f, t0, y0, times, rtol, atol).reshape(times.size, -1, 6)
    return Y[..., :3].reshape((times.size,) + shape), Y[..., 3:].reshape((times.size,) + shape)


def propagate_stm(model: ForceModel, t0: float, x0: np.ndarray, times_s: np.ndarray,
                  rtol: float = 1e-10, atol: float = 1e-10, stm: bool = True
                  ) -> tuple[np.ndarray, np.ndarray | None]:
    """Propagate states ``x0 [B, 6]`` and their state-transition matrices together
    (variational equations dPhi/dt = F(x) Phi). Returns x [T, B, 6] and Phi [T, B, 6, 6]
    (None when ``stm`` is False)."""
    x0 = np.atleast_2d(np.asarray(x0, dtype=np.float64))
    B = x0.shape[0]
    times = np.asarray(times_s, dtype=np.float64)
    if not stm:
        def g(t, y):
            s = y.reshape(B, 6)
            return np.concatenate([s[:, 3:], model.accel(t, s[:, :3], s[:, 3:])], 1).ravel()

        return _solve(g, t0, x0.ravel(), times, rtol, atol).reshape(-1, B, 6), None

    def f(t, y):
        s = y[: 6 * B].reshape(B, 6)
        Phi = y[6 * B:].reshape(B, 6, 6)
        r, v = s[:, :3], s[:, 3:]
        F = np.zeros((B, 6, 6))
        F[:, :3, 3:] = np.eye(3)
        acc, F[:, 3:, :] = model.accel_and_jacobian(t, r, v)
        ds = np.concatenate([v, acc], 1)
        return np.concatenate([ds.ravel(), (F @ Phi).ravel()])

    y0 = np.concatenate([x0.ravel(), np.tile(np.eye(6), (B, 1, 1)).ravel()])
    # error control on the state only would need a custom norm; scale atol for Phi instead
    Y = _solve(f, t0, y0, times, rtol, atol)
    return Y[:, : 6 * B].reshape(-1, B, 6), Y[:, 6 * B:].reshape(-1, B, 6, 6)


def rv_to_coe(r: np.ndarray, v: np.ndarray, mu: float = MU_EARTH) -> dict[str, np.ndarray]:
    """Classical elements (a, e, i, raan, argp, nu; km and rad) of states [..., 3]."""
    r = np.asarray(r, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    rn = np.linalg.norm(r, axis=-1)
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=-1)
    energy = 0.5 * np.sum(v * v, -1) - mu / rn
    a = -mu / (2 * energy)
    evec = np.cross(v, h) / mu - r / rn[..., None]
    e = np.linalg.norm(evec, axis=-1)
    i = np.arccos(np.clip(h[..., 2] / hn, -1, 1))
    nvec = np.stack([-h[..., 1], h[..., 0], np.zeros_like(hn)], -1)
    nn = np.linalg.norm(nvec, axis=-1)
    raan = np.arctan2(nvec[..., 1], nvec[..., 0]) % (2 * np.pi)
    argp = np.arctan2(np.sum(np.cross(nvec, evec) * h, -1) / hn, np.sum(nvec * evec, -1))
    nu = np.arctan2(np.sum(np.cross(evec, r) * h, -1) / hn, np.sum(evec * r, -1))
    return {"a": a, "e": e, "i": i, "raan": raan, "argp": argp % (2 * np.pi),
            "nu": nu % (2 * np.pi), "energy": energy, "h": hn, "n_norm": nn}


def coe_to_rv(a: float, e: float, i: float, raan: float, argp: float, nu: float,
              mu: float = MU_EARTH) -> tuple[np.ndarray, np.ndarray]:
    """Inertial position/velocity (km, km/s) from classical elements (rad)."""
    if a <= 0 or not 0 <= e < 1:
        raise ValueError(f"need a > 0 and 0 <= e < 1, got a={a}, e={e}")
    p = a * (1 - e * e)
    rp = p / (1 + e * np.cos(nu)) * np.array([np.cos(nu), np.sin(nu), 0.0])
    vp = np.sqrt(mu / p) * np.array([-np.sin(nu), e + np.cos(nu), 0.0])
    cO, sO, ci, si, cw, sw = np.cos(raan), np.sin(raan), np.cos(i), np.sin(i), np.cos(argp), np.sin(argp)
    Q = np.array([[cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
                  [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
                  [sw * si, cw * si, ci]])
    return Q @ rp, Q @ vp
