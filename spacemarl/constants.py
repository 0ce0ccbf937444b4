"""Earth constants (km, s): the one definition, used by the environments and the game.

Values as SPEC 1 (mu, equatorial radius) with the WGS84 ellipsoid and rotation rate. The EGM96
gravity field's own GM and reference radius belong to its coefficients and live with them
(``spacemarl.game.gravity.EGM96_GM``, ``EGM96_RADIUS``).
"""

from __future__ import annotations

__all__ = ["MU_EARTH_KM3_S2", "R_EARTH_KM", "J2_EARTH", "OMEGA_EARTH_RAD_S", "WGS84_A_KM",
           "WGS84_F"]

MU_EARTH_KM3_S2 = 398600.4418  # km^3/s^2, gravitational parameter (SPEC 1)
R_EARTH_KM = 6378.137  # km, equatorial radius = WGS84 semi-major axis (SPEC 1)
J2_EARTH = 1.08262668e-3  # second zonal harmonic, referred to R_EARTH_KM
OMEGA_EARTH_RAD_S = 7.292115e-5  # rad/s, Earth rotation rate
WGS84_A_KM = R_EARTH_KM  # km, WGS84 ellipsoid semi-major axis (geodetic altitude, radar site)
WGS84_F = 1.0 / 298.257223563  # WGS84 flattening
