"""Ground radar at Haystack (SPEC 8): range, azimuth, elevation and range rate."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from spacemarl.game.constants import OMEGA_EARTH, WGS84_A, WGS84_F
from spacemarl.game.orbit import earth_rotation

__all__ = ["Radar", "HAYSTACK"]


@dataclass(frozen=True)
class Radar:
    """A radar fixed on the rotating Earth. Angles in degrees, alt in km, sigmas in
    km, deg, deg, km/s. Measurements y = [range km, az rad, el rad, range rate km/s]."""

    lat_deg: float = 42.58
    lon_deg: float = -71.44
    alt_km: float = 0.0
    sigma_range: float = 0.1
    sigma_az_deg: float = 0.02
    sigma_el_deg: float = 0.02
    sigma_rr: float = 1e-4
    min_el_deg: float = 0.0
    theta0: float = 0.0

    def __post_init__(self) -> None:
        if not -90 <= self.lat_deg <= 90:
            raise ValueError(f"lat_deg must be in [-90, 90], got {self.lat_deg}")
        for k in ("sigma_range", "sigma_az_deg", "sigma_el_deg", "sigma_rr"):
            if getattr(self, k) <= 0:
                raise ValueError(f"{k} must be > 0, got {getattr(self, k)}")

    @property
    def R(self) -> np.ndarray:
        """Measurement noise covariance (4x4)."""
        s = [self.sigma_range, np.radians(self.sigma_az_deg), np.radians(self.sigma_el_deg),
             self.sigma_rr]
        return np.diag(np.square(s))

    def site_ecef(self) -> np.ndarray:
        lat, lon = np.radians(self.lat_deg), np.radians(self.lon_deg)
        e2 = WGS84_F * (2 - WGS84_F)
        N = WGS84_A / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        return np.array([(N + self.alt_km) * np.cos(lat) * np.cos(lon),
                         (N + self.alt_km) * np.cos(lat) * np.sin(lon),
                         (N * (1 - e2) + self.alt_km) * np.sin(lat)])

    def _enu(self) -> np.ndarray:
        lat, lon = np.radians(self.lat_deg), np.radians(self.lon_deg)
        sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
        return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])

    def measure(self, t: np.ndarray | float, x: np.ndarray) -> np.ndarray:
        """Noise-free measurements of inertial states ``x [..., 6]`` at times ``t``."""
        x = np.asarray(x, dtype=np.float64)
        Rm = earth_rotation(np.broadcast_to(t, x.shape[:-1]), self.theta0)
        r_f = np.einsum("...ij,...j->...i", Rm, x[..., :3])
        w = np.array([0.0, 0.0, OMEGA_EARTH])
        v_f = np.einsum("...ij,...j->...i", Rm, x[..., 3:] - np.cross(w, x[..., :3]))
        rho = r_f - self.site_ecef()
        enu = rho @ self._enu().T
        rng = np.linalg.norm(rho, axis=-1)
        az = np.arctan2(enu[..., 0], enu[..., 1])
        el = np.arcsin(np.clip(enu[..., 2] / rng, -1, 1))
        rr = np.sum(rho * v_f, -1) / rng
        return np.stack([rng, az, el, rr], -1)

    def visible(self, t: np.ndarray | float, x: np.ndarray) -> np.ndarray:
        return self.measure(t, x)[..., 2] > np.radians(self.min_el_deg)

    def jacobian(self, t: float, x: np.ndarray, h: float = 1e-4) -> np.ndarray:
        """dh/dx ``[B, 4, 6]`` by central differences (h in km and km/s * 1e-3)."""
        steps = np.array([h] * 3 + [h * 1e-3] * 3)
        E = np.eye(6) * steps
        xp = x[:, None, :] + E
        xm = x[:, None, :] - E
        d = self.measure(t, xp) - self.measure(t, xm)
        d[..., 1] = (d[..., 1] + np.pi) % (2 * np.pi) - np.pi
        return np.swapaxes(d / (2 * steps[None, :, None]), 1, 2)

    def sample(self, t: np.ndarray | float, x: np.ndarray, rng: np.random.Generator
               ) -> np.ndarray:
        y = self.measure(t, x)
        return y + rng.normal(size=y.shape) * np.sqrt(np.diag(self.R))


HAYSTACK = Radar()
