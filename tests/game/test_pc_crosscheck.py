"""Cross-check (the [crosscheck] extra): Orekit's 2-D Pc methods (Patera 2005, Laas 2015) against our Foster Pc
(spacemarl.game.pc) on the Alfano (2009) cases and the packaged CDMs. Skipped without orekit-jpype or Java.

Two comparisons per conjunction: (1) the same encounter plane (ours, spacemarl.game.pc.encounter_plane, in
the covariance's principal axes) integrated by Orekit; (2) Orekit's own projection
(ShortTermEncounter2DDefinition from GCRF Cartesian orbits and covariances) and integration.
"""
from __future__ import annotations

import json
from importlib import resources

import numpy as np
import pytest

orekit_jpype = pytest.importorskip("orekit_jpype", reason="the [crosscheck] extra (orekit-jpype) is not installed")

from spacemarl.game.cdm import read_cdm  # noqa: E402
from spacemarl.game.pc import encounter_plane, pc_foster  # noqa: E402

CASES = [c for c in json.loads(resources.files("spacemarl.data").joinpath("pc_alfano2009.json").read_text())
         if c["kind"] == "3d_states" and c.get("expected_pc") is not None]
CDMS = sorted(p for p in resources.files("spacemarl.data").joinpath("cdm").iterdir() if p.name.endswith(".cdm"))
SAME_PLANE_RTOL = 1e-7  # measured: <= 3e-8 (Laas, Alfano case 4)
OREKIT_PLANE_RTOL = 5e-7  # measured: <= 1.2e-7 (Laas, Alfano case 4)


@pytest.fixture(scope="module")
def orekit():
    import jpype
    try:
        jpype.getDefaultJVMPath()  # JAVA_HOME, or the platform's usual places
    except Exception as e:  # noqa: BLE001 - JVMNotFoundException and the like
        pytest.skip(f"no Java runtime for Orekit ({e}); install a JRE 11+ (e.g. apt-get install default-jre-headless)")
    if not jpype.isJVMStarted():
        orekit_jpype.initVM()
    from org.orekit.ssa.collision.shorttermencounter.probability import twod
    return twod


def _states(c):
    return c["r1"], c["v1"], c["C1"], c["r2"], c["v2"], c["C2"]


def _same_plane(twod, states, hbr):
    """Orekit's Patera and Laas on our encounter plane, in its principal axes (sigma_x <= sigma_y)."""
    miss, cov = encounter_plane(*states)
    w, v = np.linalg.eigh(cov)  # ascending: x is the minor axis, as Laas 2015 needs
    m = v.T @ miss
    args = (float(m[0]), float(m[1]), float(np.sqrt(w[0])), float(np.sqrt(w[1])), float(hbr))
    return twod.Patera2005().compute(*args).getValue(), twod.Laas2015().compute(*args).getValue()


def _orekit_plane(twod, states, hbr):
    from org.hipparchus.geometry.euclidean.threed import Vector3D
    from org.hipparchus.linear import Array2DRowRealMatrix
    from org.orekit.frames import FramesFactory
    from org.orekit.orbits import CartesianOrbit, OrbitType, PositionAngleType
    from org.orekit.propagation import StateCovariance
    from org.orekit.time import AbsoluteDate
    from org.orekit.utils import Constants, PVCoordinates
    frame, date = FramesFactory.getGCRF(), AbsoluteDate.J2000_EPOCH  # neither needs orekit-data
    r1, v1, C1, r2, v2, C2 = (np.asarray(x, float) for x in states)

    def orbit(r, v):
        return CartesianOrbit(PVCoordinates(Vector3D(*map(float, r)), Vector3D(*map(float, v))), frame, date,
                              Constants.IERS2010_EARTH_MU)

    def cov(C):
        full = np.zeros((6, 6))
        full[:C.shape[0], :C.shape[1]] = C
        if C.shape == (3, 3):
            full[3:, 3:] = np.eye(3)  # velocity block unused by the 2-D methods
        return StateCovariance(Array2DRowRealMatrix(full.tolist()), date, frame, OrbitType.CARTESIAN,
                               PositionAngleType.MEAN)

    d = twod.ShortTermEncounter2DDefinition(orbit(r1, v1), cov(C1), orbit(r2, v2), cov(C2), float(hbr))
    return twod.Patera2005().compute(d).getValue(), twod.Laas2015().compute(d).getValue()


@pytest.mark.parametrize("case", CASES, ids=lambda c: c["name"])
def test_alfano_cases_against_orekit(orekit, case):
    ours = pc_foster(*_states(case), case["HBR"])
    patera, laas = _same_plane(orekit, _states(case), case["HBR"])
    assert patera == pytest.approx(ours, rel=SAME_PLANE_RTOL) and laas == pytest.approx(ours, rel=SAME_PLANE_RTOL)
    patera, laas = _orekit_plane(orekit, _states(case), case["HBR"])
    assert patera == pytest.approx(ours, rel=OREKIT_PLANE_RTOL) and laas == pytest.approx(ours, rel=OREKIT_PLANE_RTOL)


@pytest.mark.parametrize("path", CDMS, ids=lambda p: p.name)
def test_cdms_against_orekit(orekit, path):
    cdm = read_cdm(path)
    o1, o2 = cdm.objects
    states = (*o1.eci_state_m(), *o2.eci_state_m())
    ours = pc_foster(*states, cdm.hbr_m)
    assert 0.0 < ours < 1.0
    for got in (*_same_plane(orekit, states, cdm.hbr_m), *_orekit_plane(orekit, states, cdm.hbr_m)):
        assert got == pytest.approx(ours, rel=OREKIT_PLANE_RTOL)
