"""Exponential atmosphere (Vallado 2013, Table 8-4) and geodetic altitude."""

from __future__ import annotations

import numpy as np

from spacemarl.game.constants import WGS84_A, WGS84_F

__all__ = ["density", "density_and_scale_height", "geodetic_altitude", "TABLE_8_4"]

# base altitude h0 (km), nominal density rho0 (kg/m^3), scale height H (km)
TABLE_8_4 = np.array([
    (0, 1.225, 7.249), (25, 3.899e-2, 6.349), (30, 1.774e-2, 6.682), (40, 3.972e-3, 7.554),
    (50, 1.057e-3, 8.382), (60, 3.206e-4, 7.714), (70, 8.770e-5, 6.549),
    (80, 1.905e-5, 5.799), (90, 3.396e-6, 5.382), (100, 5.297e-7, 5.877),
    (110, 9.661e-8, 7.263), (120, 2.438e-8, 9.473), (130, 8.484e-9, 12.636),
    (140, 3.845e-9, 16.149), (150, 2.070e-9, 22.523), (180, 5.464e-10, 29.740),
    (200, 2.789e-10, 37.105), (250, 7.248e-11, 45.546), (300, 2.418e-11, 53.628),
    (350, 9.518e-12, 53.298), (400, 3.725e-12, 58.515), (450, 1.585e-12, 60.828),
    (500, 6.967e-13, 63.822), (600, 1.454e-13, 71.835), (700, 3.614e-14, 88.667),
    (800, 1.170e-14, 124.64), (900, 5.245e-15, 181.05), (1000, 3.019e-15, 268.00),
])


def density_and_scale_height(h_km: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Density (kg/m^3) and the band's scale height (km) at geodetic altitude ``h_km``;
    below 0 km uses the sea-level band."""
    h = np.asarray(h_km, dtype=np.float64)
    i = np.clip(np.searchsorted(TABLE_8_4[:, 0], h, side="right") - 1, 0, len(TABLE_8_4) - 1)
    h0, rho0, H = TABLE_8_4[i, 0], TABLE_8_4[i, 1], TABLE_8_4[i, 2]
    return rho0 * np.exp(-(h - h0) / H), H


def density(h_km: np.ndarray | float) -> np.ndarray:
    """Density (kg/m^3) at geodetic altitude ``h_km`` (Vallado 2013, Table 8-4)."""
    return density_and_scale_height(h_km)[0]


def geodetic_altitude(r_ecef_km: np.ndarray) -> np.ndarray:
    """Height above the WGS84 ellipsoid (km) for Earth-fixed positions ``[..., 3]``.

    One fixed-point step on the geodetic latitude; the height formula is stationary in the
    latitude, so the error is ~r dlat^2 / 2 (below 1 cm up to GEO altitudes)."""
    r = np.asarray(r_ecef_km, dtype=np.float64)
    x, y, z = r[..., 0], r[..., 1], r[..., 2]
    p = np.hypot(x, y)
    e2 = WGS84_F * (2.0 - WGS84_F)
    lat = np.arctan2(z, p * (1.0 - e2))
    for _ in range(1):
        N = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
        lat = np.arctan2(z + e2 * N * np.sin(lat), p)
    N = WGS84_A / np.sqrt(1.0 - e2 * np.sin(lat) ** 2)
    cl, sl = np.cos(lat), np.sin(lat)
    return p * cl + z * sl - WGS84_A * np.sqrt(1.0 - e2 * sl * sl)
