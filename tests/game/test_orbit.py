"""Orbit propagation against conservation laws and analytic secular rates."""

import numpy as np
import pytest
from scipy.special import lpmv

from spacemarl.game.atmosphere import density, geodetic_altitude
from scipy.integrate import solve_ivp

from spacemarl.game.constants import J2_EARTH, MU_EARTH, OMEGA_EARTH, R_EARTH, WGS84_A
from spacemarl.game.gravity import (EGM96_GM, EGM96_RADIUS, accel_harmonics, accel_j2,
                                    j2_from_egm96, load_egm96)
from spacemarl.game.orbit import ForceModel, coe_to_rv, propagate, rv_to_coe


def test_two_body_conserves_energy_and_momentum_over_a_day():
    r0, v0 = coe_to_rv(7000.0, 0.02, np.radians(51.6), 0.3, 0.5, 0.1)
    r, v = propagate(r0, v0, np.linspace(0, 86400, 13))
    c = rv_to_coe(r, v)
    assert np.max(np.abs(c["energy"] / c["energy"][0] - 1)) < 1e-10
    h = np.cross(r, v)
    assert np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0]) < 1e-10


def test_j2_nodal_regression_matches_secular_rate():
    a, e, i = 7000.0, 0.001, np.radians(51.6)
    r0, v0 = coe_to_rv(a, e, i, 0.3, 0.5, 0.1)
    t = np.linspace(0, 86400, 97)
    r, v = propagate(r0, v0, t, gravity="j2", rtol=1e-10, atol=1e-9)
    raan = np.unwrap(rv_to_coe(r, v)["raan"])
    n = np.sqrt(MU_EARTH / a**3)
    rate = -1.5 * n * J2_EARTH * (R_EARTH / (a * (1 - e * e))) ** 2 * np.cos(i)
    fit = np.polyfit(t, raan, 1)[0]
    assert fit == pytest.approx(rate, rel=1e-2)


def test_degree2_order0_harmonics_equal_j2():
    # the EGM96 field truncated to (2, 0) is point mass + J2 with the field's own GM, radius
    # and J2 (the "j2" force model uses the Earth constants instead, so it is compared with
    # an orbit integrated here from accel_j2 with the EGM96 values)
    rng = np.random.default_rng(0)
    r = rng.normal(size=(50, 3))
    r *= (6600 + 3000 * rng.random((50, 1))) / np.linalg.norm(r, axis=1, keepdims=True)
    C, S = load_egm96(2, 0)
    egm96_j2 = dict(j2=j2_from_egm96(), mu=EGM96_GM, re=EGM96_RADIUS)
    np.testing.assert_allclose(accel_harmonics(r, C, S), accel_j2(r, **egm96_j2), rtol=1e-13,
                               atol=1e-18)
    r0, v0 = coe_to_rv(6900.0, 0.01, 1.0, 0.2, 0.3, 0.4)
    t = np.linspace(0, 5400, 4)
    a = propagate(r0, v0, t, gravity=(2, 0), rtol=1e-11)[0]
    sol = solve_ivp(lambda _, y: np.concatenate([y[3:], accel_j2(y[:3], **egm96_j2)]),
                    (0, t[-1]), np.concatenate([r0, v0]), t_eval=t, method="DOP853",
                    rtol=1e-11, atol=1e-12)
    np.testing.assert_allclose(a, sol.y[:3].T, atol=1e-6)


def test_j2_model_constants_agree_with_egm96():
    # J2_EARTH (referred to R_EARTH) against EGM96's -C20 rescaled from its own GM and radius:
    # the J2 potential term scales with GM J2 R^2
    j2_96 = j2_from_egm96() * EGM96_GM * EGM96_RADIUS**2 / (MU_EARTH * R_EARTH**2)
    assert J2_EARTH == pytest.approx(j2_96, rel=1e-6)
    assert MU_EARTH == pytest.approx(EGM96_GM, rel=1e-8)  # two estimates of one GM


def test_harmonic_acceleration_is_the_gradient_of_an_independent_potential():
    N = 8
    C, S = load_egm96(N, N)

    def U(p):  # scipy Legendre functions (Condon-Shortley phase removed)
        rn = np.linalg.norm(p)
        s, lam = p[2] / rn, np.arctan2(p[1], p[0])
        tot = sum((EGM96_RADIUS / rn) ** n * (-1) ** m * lpmv(m, n, s)
                  * (C[n, m] * np.cos(m * lam) + S[n, m] * np.sin(m * lam))
                  for n in range(N + 1) for m in range(n + 1))
        return EGM96_GM / rn * tot

    p = np.array([4800.0, -3900.0, 3300.0])
    h = 1e-2
    grad = np.array([(U(p + h * e) - U(p - h * e)) / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(accel_harmonics(p, C, S), grad, rtol=1e-7)


def test_drag_decay_matches_analytic_rate():
    # circular equatorial orbit: v_rel = v - omega r is tangential, so
    # da/dt = -rho B sqrt(mu a) (1 - omega a / v)^2 exactly (first order in drag)
    a = WGS84_A + 400.0
    r0, v0 = coe_to_rv(a, 0.0, 0.0, 0.0, 0.0, 0.0)
    model = ForceModel("two_body", drag=True)
    t = np.linspace(0, 6 * 5554.0, 7)
    r, v = propagate(r0, v0, t, drag=True, rtol=1e-11)
    sma = rv_to_coe(r, v)["a"]
    vc = np.sqrt(MU_EARTH / a)
    rho = density(400.0)
    rate_km = -rho * model.ballistic * np.sqrt(MU_EARTH * 1e9 * a * 1e3) * (1 - OMEGA_EARTH * a / vc) ** 2 / 1e3
    fit = np.polyfit(t, sma, 1)[0]
    assert fit < 0
    assert fit == pytest.approx(rate_km, rel=2e-2)


def test_atmosphere_table_and_altitude():
    assert density(400.0) == pytest.approx(3.725e-12)
    assert density(425.0) == pytest.approx(3.725e-12 * np.exp(-25 / 58.515))
    assert geodetic_altitude(np.array([WGS84_A + 500.0, 0, 0])) == pytest.approx(500.0)
    b = WGS84_A * (1 - 1 / 298.257223563)
    assert geodetic_altitude(np.array([0, 0, b + 300.0])) == pytest.approx(300.0, abs=1e-6)


def test_bad_inputs():
    r0, v0 = coe_to_rv(7000.0, 0.0, 0.5, 0, 0, 0)
    with pytest.raises(ValueError, match="strictly increasing"):
        propagate(r0, v0, [0.0, 10.0, 5.0])
    with pytest.raises(ValueError, match="gravity"):
        propagate(r0, v0, [0.0, 10.0], gravity="j4")
    with pytest.raises(ValueError, match="degree"):
        propagate(r0, v0, [0.0, 10.0], gravity=(30, 2))
    with pytest.raises(ValueError, match="mass"):
        propagate(r0, v0, [0.0, 10.0], mass=-1.0)
