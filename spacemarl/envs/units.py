"""Physical constants and the physical <-> nondimensional ("core") unit system (SPEC 1)."""
from __future__ import annotations

import math
from dataclasses import dataclass

from spacemarl.constants import J2_EARTH, MU_EARTH_KM3_S2, R_EARTH_KM  # the one definition

__all__ = ["MU_EARTH_KM3_S2", "R_EARTH_KM", "J2_EARTH", "Units", "mean_motion_rad_s",
           "schweighart_sedwick_c"]


@dataclass(frozen=True)
class Units:
    """Core length unit L [km] and time unit tau [s]; every core quantity is expressed in them."""

    length_km: float = 1.0
    time_s: float = 300.0

    def to_core_time(self, seconds: float) -> float:
        return seconds / self.time_s

    def to_core_accel(self, accel_mps2: float) -> float:
        """Acceleration in m/s^2 -> L / tau^2."""
        return accel_mps2 * 1e-3 * self.time_s**2 / self.length_km

    def velocity_to_mps(self, v_core: float) -> float:
        """Velocity in L / tau -> m/s."""
        return v_core * self.length_km * 1e3 / self.time_s


def mean_motion_rad_s(altitude_km: float) -> float:
    """Mean motion of a circular orbit at ``altitude_km`` above the equatorial radius."""
    r = R_EARTH_KM + altitude_km
    return math.sqrt(MU_EARTH_KM3_S2 / r**3)


def schweighart_sedwick_c(altitude_km: float, inclination_deg: float) -> float:
    """Schweighart-Sedwick J2 factor c = sqrt(1 + s), s = 3 J2 R_e^2 / (8 r^2) (1 + 3 cos 2i)."""
    r = R_EARTH_KM + altitude_km
    s = 3.0 * J2_EARTH * R_EARTH_KM**2 / (8.0 * r**2) * (1.0 + 3.0 * math.cos(2.0 * math.radians(inclination_deg)))
    return math.sqrt(1.0 + s)
