"""Earth gravity: point mass, J2, and EGM96 spherical harmonics to degree/order 21.

Harmonic accelerations use the Cunningham V/W recursion (Montenbruck & Gill 2000, 3.2)
on un-normalised coefficients, evaluated in Earth-fixed axes, in a numba kernel. They use
the field's own GM and reference radius (``EGM96_GM``, ``EGM96_RADIUS``: the coefficients
are defined with them); point mass and J2 use the Earth constants of ``spacemarl.constants``.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from math import lgamma

import numpy as np

from spacemarl.constants import J2_EARTH, MU_EARTH_KM3_S2, R_EARTH_KM
from spacemarl.utils.jit import njit_cached

__all__ = ["load_egm96", "accel_two_body", "accel_j2", "accel_harmonics", "j2_from_egm96",
           "MAX_DEGREE", "EGM96_GM", "EGM96_RADIUS"]

MAX_DEGREE = 21
EGM96_GM = 398600.4415  # km^3/s^2, GM of the EGM96 field (Lemoine et al. 1998)
EGM96_RADIUS = 6378.1363  # km, reference radius of the EGM96 coefficients


@lru_cache(maxsize=None)
def _egm96_table() -> np.ndarray:
    text = resources.files("spacemarl.data").joinpath("egm96_to21.txt").read_text()
    return np.loadtxt(text.splitlines())


def load_egm96(degree: int, order: int) -> tuple[np.ndarray, np.ndarray]:
    """Un-normalised C, S ``[degree + 1, degree + 1]`` (index [n, m]) from egm96_to21.txt,
    truncated to ``m <= order``; C[0, 0] = 1 (the central term)."""
    if not (isinstance(degree, (int, np.integer)) and isinstance(order, (int, np.integer))):
        raise ValueError(f"degree and order must be integers, got {degree!r}, {order!r}")
    if not 0 <= degree <= MAX_DEGREE:
        raise ValueError(f"degree must be in [0, {MAX_DEGREE}], got {degree}")
    if not 0 <= order <= degree:
        raise ValueError(f"order must be in [0, degree={degree}], got {order}")
    C = np.zeros((degree + 1, degree + 1))
    S = np.zeros_like(C)
    for n, m, c, s, *_ in _egm96_table():
        n, m = int(n), int(m)
        if n <= degree and m <= order:
            k = 1.0 if m == 0 else 2.0
            norm = np.sqrt(k * (2 * n + 1) * np.exp(lgamma(n - m + 1) - lgamma(n + m + 1)))
            C[n, m] = c * norm
            S[n, m] = s * norm
    C[0, 0] = 1.0
    C[1, :] = 0.0
    S[1, :] = 0.0
    return C, S


@lru_cache(maxsize=None)
def j2_from_egm96() -> float:
    """J2 = -C20 (un-normalised) of EGM96, referred to ``EGM96_RADIUS``."""
    return -load_egm96(2, 0)[0][2, 0]


def accel_two_body(r: np.ndarray, mu: float = MU_EARTH_KM3_S2) -> np.ndarray:
    """Point-mass acceleration (km/s^2) for positions ``[..., 3]`` km."""
    rn = np.linalg.norm(r, axis=-1, keepdims=True)
    return -mu * r / rn**3


def accel_j2(r: np.ndarray, j2: float | None = None, mu: float = MU_EARTH_KM3_S2,
             re: float = R_EARTH_KM) -> np.ndarray:
    """Point mass + J2 acceleration (km/s^2); J2 axis = z (valid in any frame sharing z).
    ``j2`` (default ``J2_EARTH``) is referred to the radius ``re``."""
    j2 = J2_EARTH if j2 is None else j2
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    r2 = x * x + y * y + z * z
    rn = np.sqrt(r2)
    k = -1.5 * j2 * mu * re**2 / rn**5
    f = 5.0 * z * z / r2
    aj = np.stack([k * x * (1.0 - f), k * y * (1.0 - f), k * z * (3.0 - f)], axis=-1)
    return accel_two_body(r, mu) + aj


@njit_cached()
def _harmonics(r: np.ndarray, C: np.ndarray, S: np.ndarray, mu: float, re: float) -> np.ndarray:
    N = C.shape[0] - 1
    out = np.empty_like(r)
    V = np.zeros((N + 3, N + 3))
    W = np.zeros((N + 3, N + 3))
    for p in range(r.shape[0]):
        x, y, z = r[p, 0], r[p, 1], r[p, 2]
        r2 = x * x + y * y + z * z
        rho = re * re / r2
        x0, y0, z0 = re * x / r2, re * y / r2, re * z / r2
        V[0, 0] = re / np.sqrt(r2)
        W[0, 0] = 0.0
        V[1, 0] = z0 * V[0, 0]
        W[1, 0] = 0.0
        for n in range(2, N + 2):
            V[n, 0] = ((2 * n - 1) * z0 * V[n - 1, 0] - (n - 1) * rho * V[n - 2, 0]) / n
            W[n, 0] = 0.0
        for m in range(1, N + 2):
            V[m, m] = (2 * m - 1) * (x0 * V[m - 1, m - 1] - y0 * W[m - 1, m - 1])
            W[m, m] = (2 * m - 1) * (x0 * W[m - 1, m - 1] + y0 * V[m - 1, m - 1])
            if m <= N:
                V[m + 1, m] = (2 * m + 1) * z0 * V[m, m]
                W[m + 1, m] = (2 * m + 1) * z0 * W[m, m]
            for n in range(m + 2, N + 2):
                V[n, m] = ((2 * n - 1) * z0 * V[n - 1, m] - (n + m - 1) * rho * V[n - 2, m]) / (n - m)
                W[n, m] = ((2 * n - 1) * z0 * W[n - 1, m] - (n + m - 1) * rho * W[n - 2, m]) / (n - m)
        ax = ay = az = 0.0
        for m in range(0, N + 1):
            for n in range(m, N + 1):
                c = C[n, m]
                if m == 0:
                    ax -= c * V[n + 1, 1]
                    ay -= c * W[n + 1, 1]
                    az -= (n + 1) * c * V[n + 1, 0]
                else:
                    s = S[n, m]
                    if c == 0.0 and s == 0.0:
                        continue
                    fac = 0.5 * (n - m + 1) * (n - m + 2)
                    ax += 0.5 * (-c * V[n + 1, m + 1] - s * W[n + 1, m + 1]) + fac * (
                        c * V[n + 1, m - 1] + s * W[n + 1, m - 1])
                    ay += 0.5 * (-c * W[n + 1, m + 1] + s * V[n + 1, m + 1]) + fac * (
                        -c * W[n + 1, m - 1] + s * V[n + 1, m - 1])
                    az += (n - m + 1) * (-c * V[n + 1, m] - s * W[n + 1, m])
        k = mu / (re * re)
        out[p, 0], out[p, 1], out[p, 2] = k * ax, k * ay, k * az
    return out


def accel_harmonics(r_ecef: np.ndarray, C: np.ndarray, S: np.ndarray, mu: float = EGM96_GM,
                    re: float = EGM96_RADIUS) -> np.ndarray:
    """Acceleration (km/s^2, Earth-fixed axes) of the harmonic field (C, S from load_egm96,
    central term included) at Earth-fixed positions ``[..., 3]`` km; ``mu`` and ``re`` are
    the field's GM and reference radius."""
    r = np.asarray(r_ecef, dtype=np.float64)
    flat = np.ascontiguousarray(r.reshape(-1, 3))
    return _harmonics(flat, C, S, mu, re).reshape(r.shape)
