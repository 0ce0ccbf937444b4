"""Foster Pc against the Alfano (2009) cases (NASA CARA) and an independent quadrature."""

import json
import re
import subprocess
import sys
import warnings
from importlib import resources

import numpy as np
import pytest
from scipy import integrate

from spacemarl.game.cdm import CDMError, parse_cdm, read_cdm
from spacemarl.game.pc import encounter_plane, pc_foster, pc_foster_encounter

CASES = json.loads(resources.files("spacemarl.data").joinpath("pc_alfano2009.json").read_text())
CDM_DIR = resources.files("spacemarl.data").joinpath("cdm")
# The accuracy the pc module docstring claims (measured: worst Alfano case 4.7e-10 relative;
# on 15,000 random geometries worst absolute error 2.8e-8, worst relative error 1.7e-6 where
# Pc >= 1e-6, 99th percentile of the relative error 5e-9)
ALFANO_RTOL = 1e-9
RANDOM_ATOL = 3e-8
RANDOM_RTOL = 2e-6  # where Pc >= RANDOM_RTOL_FROM
RANDOM_RTOL_FROM = 1e-6
RANDOM_RTOL_Q99 = 1e-7  # 99th percentile of the relative error


def _args(c):
    return c["r1"], c["v1"], c["C1"], c["r2"], c["v2"], c["C2"], c["HBR"]


@pytest.mark.parametrize("case", [c for c in CASES if c["expected_pc"] is not None],
                         ids=lambda c: c["name"])
def test_alfano_cases(case):
    pc = pc_foster(*_args(case))
    assert isinstance(pc, float)
    assert abs(pc - case["expected_pc"]) <= ALFANO_RTOL * case["expected_pc"]


def test_alfano_case12_identical_orbits_is_undefined():
    case = CASES[11]
    assert case["expected_pc"] is None
    with pytest.raises(ValueError, match="zero relative velocity"):
        pc_foster(*_args(case))


def test_batched_equals_single_and_returns_array():
    cases = [c for c in CASES if c["expected_pc"] is not None]
    cols = [np.array([np.asarray(c[k], float)[:3, :3] if k[0] == "C" else c[k] for c in cases])
            for k in ("r1", "v1", "C1", "r2", "v2", "C2", "HBR")]
    out = pc_foster(*cols)
    assert isinstance(out, np.ndarray) and out.shape == (len(cases),)
    np.testing.assert_allclose(out, [c["expected_pc"] for c in cases], rtol=ALFANO_RTOL)


def _dblquad_pc(miss, cov, R):
    Ci = np.linalg.inv(cov)
    norm = 1.0 / (2 * np.pi * np.sqrt(np.linalg.det(cov)))

    def f(z, x):
        d = np.array([x, z]) - miss
        return norm * np.exp(-0.5 * d @ Ci @ d)

    return integrate.dblquad(f, -R, R, lambda x: -np.sqrt(R * R - x * x),
                             lambda x: np.sqrt(R * R - x * x), epsabs=0, epsrel=1e-11)[0]


def test_encounter_form_matches_independent_2d_quadrature():
    rng = np.random.default_rng(3)
    miss, cov, ref = [], [], []
    for _ in range(12):
        sx, sz = 10 ** rng.uniform(-1, 1, 2)
        th = rng.uniform(0, np.pi)
        Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        C = Rm @ np.diag([sx**2, sz**2]) @ Rm.T
        m = rng.normal(size=2) * 1.5
        miss.append(m)
        cov.append(C)
        ref.append(_dblquad_pc(m, C, 1.0))
    out = pc_foster_encounter(np.array(miss), np.array(cov), 1.0)
    _assert_claimed_accuracy(out, ref)


def test_encounter_plane_projection_reproduces_state_form():
    c = CASES[4]
    miss, cov = encounter_plane(*_args(c)[:6])
    assert miss[0] == pytest.approx(np.linalg.norm(np.subtract(c["r1"], c["r2"])))
    assert pc_foster_encounter(miss, cov, c["HBR"]) == pytest.approx(c["expected_pc"],
                                                                      rel=ALFANO_RTOL)


def test_bad_inputs_name_the_input():
    c = CASES[0]
    args = list(_args(c))
    with pytest.raises(ValueError, match=r"hbr \(hard-body radius\) must be in \[0, inf\]"):
        pc_foster(*args[:6], -1.0)
    bad = np.array(c["C1"])
    bad[0, 0] = -bad[0, 0]
    with pytest.raises(ValueError, match="C1 is not symmetric positive semi-definite"):
        pc_foster(args[0], args[1], bad, *args[3:])
    asym = np.array(c["C2"])
    asym[0, 1] += 100.0
    with pytest.raises(ValueError, match="C2"):
        pc_foster(*args[:5], asym, args[6])
    with pytest.raises(ValueError, match="cov_2x2"):
        pc_foster_encounter([1.0, 0.0], [[1.0, 2.0], [2.0, 1.0]], 1.0)
    with pytest.raises(ValueError, match="r1"):
        pc_foster([1.0, 2.0], *args[1:])


def test_cdm_files_reproduce_the_json_cases():
    files = sorted(p for p in CDM_DIR.iterdir() if p.name.endswith(".cdm"))
    assert files
    for f in files:
        k = int(f.name[-6:-4])
        cdm = read_cdm(f)
        r1, v1, C1 = cdm.objects[0].eci_state_m()
        r2, v2, C2 = cdm.objects[1].eci_state_m()
        case = CASES[k - 1]
        np.testing.assert_allclose(C1[:3, :3], np.asarray(case["C1"])[:3, :3], rtol=1e-6,
                                   atol=1e-6 * np.abs(case["C1"]).max())
        pc = pc_foster(r1, v1, C1, r2, v2, C2, cdm.hbr_m)
        assert pc == pytest.approx(case["expected_pc"], rel=2e-4)  # CDM rounds r to 1 mm


def test_cdm_errors_give_line_and_field():
    text = (CDM_DIR / "AlfanoTestCase01.cdm").read_text().splitlines()
    i = next(n for n, line in enumerate(text) if line.startswith("X "))
    bad = text.copy()
    bad[i] = "X = not_a_number [km]"
    with pytest.raises(CDMError, match=rf":{i + 1}: field X "):
        parse_cdm("\n".join(bad))
    bad = text.copy()
    bad[3] = "THIS LINE HAS NO EQUALS"
    with pytest.raises(CDMError, match=":4: expected 'KEY = VALUE'"):
        parse_cdm("\n".join(bad))
    missing = [line for line in text if not line.startswith("CT_T")]
    with pytest.raises(CDMError, match="missing field CT_T"):
        parse_cdm("\n".join(missing))


def test_cli_prints_pc(tmp_path):
    f = CDM_DIR / "AlfanoTestCase03.cdm"
    out = subprocess.run([sys.executable, "-m", "spacemarl.game.pc", str(f)],
                         capture_output=True, text=True, check=True).stdout
    assert "TCA" in out and "miss distance" in out and "relative speed" in out
    pc = float(out.split("Pc (Foster 2D) :")[1].split()[0])
    assert pc == pytest.approx(CASES[2]["expected_pc"], rel=2e-4)
    bad = tmp_path / "bad.cdm"
    bad.write_text("CCSDS_CDM_VERS = 1.0\nTCA\n")
    res = subprocess.run([sys.executable, "-m", "spacemarl.game.pc", str(bad)],
                         capture_output=True, text=True)
    assert res.returncode == 1 and "bad.cdm:2" in res.stderr


def _quad_pc(xm, zm, sx, sz, R):
    """Independent 1-D adaptive quadrature (principal axes, exact inner erf)."""
    from scipy.special import erf

    def f(x):
        h = np.sqrt(max(R * R - x * x, 0.0))
        return (np.exp(-0.5 * ((x - xm) / sx) ** 2) / (np.sqrt(2 * np.pi) * sx)
                * 0.5 * (erf((zm + h) / (np.sqrt(2) * sz)) - erf((zm - h) / (np.sqrt(2) * sz))))

    lo, hi = max(-R, xm - 12 * sx), min(R, xm + 12 * sx)
    if lo >= hi:
        return 0.0
    pts = [xm] if lo < xm < hi else None
    return integrate.quad(f, lo, hi, epsabs=0, epsrel=1e-12, limit=500, points=pts)[0]


def _assert_claimed_accuracy(out, ref):
    """The pc docstring's claim on random geometries: |error| <= RANDOM_ATOL everywhere,
    relative error <= RANDOM_RTOL where Pc >= RANDOM_RTOL_FROM and <= RANDOM_RTOL_Q99 for 99 %
    of the geometries."""
    out, ref = np.asarray(out), np.asarray(ref)
    err = np.abs(out - ref)
    assert err.max() <= RANDOM_ATOL, f"max abs error {err.max():.3g} at Pc {ref[err.argmax()]:.3g}"
    rel = err / ref
    big = ref >= RANDOM_RTOL_FROM
    assert rel[big].max() <= RANDOM_RTOL, (f"max rel error {rel[big].max():.3g} at Pc "
                                           f"{ref[big][rel[big].argmax()]:.3g}")
    assert np.quantile(rel, 0.99) <= RANDOM_RTOL_Q99, f"99th percentile {np.quantile(rel, 0.99):.3g}"


def test_random_geometries_from_tiny_to_huge_covariance():
    rng = np.random.default_rng(7)
    miss, cov, ref = [], [], []
    while len(ref) < 300:
        sx = 10 ** rng.uniform(-2, 1.5)
        sz = sx * 10 ** rng.uniform(0, 3)
        xm, zm = np.abs(rng.normal(size=2)) * 10 ** rng.uniform(-2, 0.7, 2)
        with warnings.catch_warnings():  # quad's roundoff notes near its 1e-12 target
            warnings.simplefilter("ignore", integrate.IntegrationWarning)
            r = _quad_pc(xm, zm, sx, sz, 1.0)
        if r < 1e-10:
            continue
        th = rng.uniform(0, np.pi)  # rotate the principal frame to a random orientation
        Rm = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        miss.append(Rm @ [xm, zm])
        cov.append(Rm @ np.diag([sx**2, sz**2]) @ Rm.T)
        ref.append(r)
    out = pc_foster_encounter(np.array(miss), np.array(cov), 1.0)
    _assert_claimed_accuracy(out, ref)


def test_tail_dominated_geometry_keeps_the_absolute_bound():
    # the miss lies several sigma outside the disk along both axes: much of the integrand's
    # mass lies off the +-6 sigma narrow-axis window, so only the absolute bound holds (the
    # relative error here is 2.2e-4, the example of the pc docstring)
    xm, zm, sx, sz = 0.9771239668495502, 0.8855213851770991, 0.050771070960555234, 0.07743808935888913
    ref = _quad_pc(xm, zm, sx, sz, 1.0)
    assert 1e-7 < ref < 1e-6
    out = pc_foster_encounter([xm, zm], np.diag([sx**2, sz**2]), 1.0)
    assert abs(out - ref) <= RANDOM_ATOL


# NASA CARA's PcCircle unit test "testMultipleElements" (SI units; HBR from 0 to Inf). Its
# radii of 1 to 30 km are left out: there its values differ by ~1e-4 from a 30-digit
# quadrature over this module's encounter-plane projection (which pc_foster matches to 1e-13).
CARA_MULTI = dict(
    r1=[-6.227006552549310e+06, -3.000839638747010e+06, -1.932569099062626e+05],
    v1=[2.983983865443772e+03, -5.973188938878403e+03, -3.622262843716804e+03],
    C1=[[2.329248149898317e+04, -4.624097512511387e+04, -2.810352472705708e+04],
        [-4.624097512511387e+04, 9.189373058443272e+04, 5.583858286675660e+04],
        [-2.810352472705708e+04, 5.583858286675660e+04, 3.396506000245927e+04]],
    r2=[-6.231009268962734e+06, -2.993196148130401e+06, -1.761401651747054e+05],
    v2=[-3.255968208692156e+02, 9.946514541875586e+02, -7.507340539210305e+03],
    C2=[[3.689149893147051e+07, -1.200669748208798e+08, 9.002535247181211e+08],
        [-1.200669748208798e+08, 3.907735722225543e+08, -2.929990982074453e+09],
        [9.002535247181211e+08, -2.929990982074453e+09, 2.196888928197153e+10]])
CARA_HBR = [0.0, 1e1, 1e2, np.inf]
CARA_PC = [0.0, 2.514939701718358e-15, 1.232312816404174e-05, 1.0]


def test_hbr_zero_and_infinite_as_cara():
    c = CARA_MULTI
    args = (c["r1"], c["v1"], c["C1"], c["r2"], c["v2"], c["C2"])
    out = pc_foster(*args, np.array(CARA_HBR))  # vectorised over hbr
    np.testing.assert_allclose(out, CARA_PC, rtol=1e-10, atol=0)
    assert pc_foster(*args, 0.0) == 0.0 and pc_foster(*args, np.inf) == 1.0
    miss, cov = encounter_plane(*args)
    assert pc_foster_encounter(miss, cov, 0.0) == 0.0
    assert pc_foster_encounter(miss, cov, float("inf")) == 1.0
    enc = pc_foster_encounter(np.stack([miss] * 4), np.stack([cov] * 4), np.array(CARA_HBR))
    np.testing.assert_allclose(enc, CARA_PC, rtol=1e-10, atol=0)
    # the state-form batch and every Alfano case: 0 and 1 whatever the geometry
    cases = [x for x in CASES if x["expected_pc"] is not None]
    cols = [np.array([np.asarray(x[k], float)[:3, :3] if k[0] == "C" else x[k] for x in cases])
            for k in ("r1", "v1", "C1", "r2", "v2", "C2")]
    assert np.all(pc_foster(*cols, 0.0) == 0.0) and np.all(pc_foster(*cols, np.inf) == 1.0)


@pytest.mark.parametrize("bad", [-1.0, -np.inf, np.nan])
def test_negative_or_nan_hbr_is_a_clear_error(bad):
    c = CASES[0]
    args = _args(c)[:6]
    msg = r"hbr \(hard-body radius\) must be in \[0, inf\] \(0 gives Pc = 0, inf gives Pc = 1\), got "
    with pytest.raises(ValueError, match=msg + re.escape(repr(float(bad))) + "$"):
        pc_foster(*args, bad)
    with pytest.raises(ValueError, match=msg + re.escape(repr(float(bad))) + " at hbr\\[2\\]$"):
        pc_foster(*args, np.array([1.0, 0.0, bad, np.inf]))
    with pytest.raises(ValueError, match=msg + re.escape(repr(float(bad)))):
        pc_foster_encounter([1.0, 0.0], np.eye(2), bad)
    with pytest.raises(ValueError, match=msg + re.escape(repr(float(bad))) + " at hbr\\[1, 0\\]$"):
        pc_foster_encounter([1.0, 0.0], np.eye(2), np.array([[1.0], [bad]]))
