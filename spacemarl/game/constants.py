"""Earth constants (km, s) shared by the game's orbit, radar and EKF modules."""

MU_EARTH = 398600.4415  # km^3/s^2, EGM96
R_EARTH = 6378.1363  # km, EGM96 reference radius
OMEGA_EARTH = 7.292115e-5  # rad/s, Earth rotation rate
WGS84_F = 1.0 / 298.257223563  # flattening (geodetic altitude, radar site)
WGS84_A = 6378.137  # km
