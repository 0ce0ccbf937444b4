"""One definition of each Earth constant (spacemarl.constants), shared by envs and game."""

import re
from pathlib import Path

import pytest

import spacemarl
from spacemarl import constants
from spacemarl.envs import units
from spacemarl.game import constants as game_constants
from spacemarl.game import gravity

# SPEC 1, "orbit" row: mu = 398600.4418 km^3/s^2, R_e = 6378.137 km (transcribed; the test
# below also reads SPEC.md itself where the project's shared folder is present)
SPEC1_MU = 398600.4418
SPEC1_RE = 6378.137
SPEC = Path(spacemarl.__file__).resolve().parents[2] / "shared" / "SPEC.md"


def test_envs_and_game_expose_the_same_objects():
    assert units.MU_EARTH_KM3_S2 is constants.MU_EARTH_KM3_S2
    assert units.R_EARTH_KM is constants.R_EARTH_KM
    assert units.J2_EARTH is constants.J2_EARTH
    assert game_constants.MU_EARTH is constants.MU_EARTH_KM3_S2
    assert game_constants.R_EARTH is constants.R_EARTH_KM
    assert game_constants.J2_EARTH is constants.J2_EARTH
    assert game_constants.OMEGA_EARTH is constants.OMEGA_EARTH_RAD_S
    assert game_constants.WGS84_A is constants.WGS84_A_KM
    assert game_constants.WGS84_F is constants.WGS84_F


def test_values_are_spec_1():
    assert constants.MU_EARTH_KM3_S2 == SPEC1_MU
    assert constants.R_EARTH_KM == SPEC1_RE
    # the default point-mass and J2 models use them; only the harmonics use EGM96's own
    assert gravity.accel_two_body.__defaults__ == (SPEC1_MU,)
    assert gravity.accel_j2.__defaults__ == (None, SPEC1_MU, SPEC1_RE)
    assert gravity.accel_harmonics.__defaults__ == (gravity.EGM96_GM, gravity.EGM96_RADIUS)


def test_values_match_the_spec_file():
    if not SPEC.exists():
        pytest.skip(f"{SPEC} not present (a clone without the project's shared folder)")
    row = next(line for line in SPEC.read_text().splitlines() if line.startswith("| orbit |"))
    mu = float(re.search(r"mu = ([0-9.]+) km\^3/s\^2", row).group(1))
    re_km = float(re.search(r"R_e = ([0-9.]+) km", row).group(1))
    assert (constants.MU_EARTH_KM3_S2, constants.R_EARTH_KM) == (mu, re_km)


def test_no_other_module_defines_an_earth_constant():
    # numeric literals of GM, the equatorial radius, J2, the rotation rate and the WGS84
    # flattening may appear only in spacemarl/constants.py (and EGM96's own GM and radius
    # in gravity.py, next to its coefficients)
    pattern = re.compile(r"(?<![\w.])(3986004\d*|398600\.\d+|6378\.\d+|1\.0826\d*e-3|"
                         r"7\.292\d*e-5|298\.257\d*)")
    root = Path(spacemarl.__file__).parent
    found = {}
    for f in root.rglob("*.py"):
        hits = pattern.findall(f.read_text())
        if hits:
            found[f.relative_to(root).as_posix()] = sorted(hits)
    assert found == {"constants.py": ["1.08262668e-3", "298.257223563", "398600.4418",
                                      "6378.137", "7.292115e-5"],
                     "game/gravity.py": ["398600.4415", "6378.1363"]}
