"""Earth constants under the game's short names: the objects of ``spacemarl.constants``
(the one definition, SPEC 1), re-exported for the orbit, radar, atmosphere and EKF modules."""

from spacemarl.constants import J2_EARTH, MU_EARTH_KM3_S2 as MU_EARTH
from spacemarl.constants import OMEGA_EARTH_RAD_S as OMEGA_EARTH
from spacemarl.constants import R_EARTH_KM as R_EARTH
from spacemarl.constants import WGS84_A_KM as WGS84_A
from spacemarl.constants import WGS84_F

__all__ = ["MU_EARTH", "R_EARTH", "J2_EARTH", "OMEGA_EARTH", "WGS84_A", "WGS84_F"]
