"""Radar geometry and EKF consistency (NEES) over several Haystack passes."""

import numpy as np
import pytest
from scipy.stats import chi2

from spacemarl.game.ekf import default_q, leo_truth_state, simulate_tracking
from spacemarl.game.orbit import ForceModel, earth_rotation, propagate
from spacemarl.game.radar import Radar


def test_radar_zenith_and_range_rate():
    radar = Radar()
    site = radar.site_ecef()
    up = np.array([np.cos(np.radians(42.58)) * np.cos(np.radians(-71.44)),
                   np.cos(np.radians(42.58)) * np.sin(np.radians(-71.44)),
                   np.sin(np.radians(42.58))])
    x = np.concatenate([site + 500.0 * up, np.zeros(3)])
    y = radar.measure(0.0, x)
    assert y[0] == pytest.approx(500.0, rel=1e-9)
    assert y[2] == pytest.approx(np.pi / 2, abs=1e-6)
    # range rate equals the time derivative of range along a trajectory
    r0, v0 = x[:3] + np.array([0.0, 0.0, 6000.0]), np.array([7.0, 1.0, -1.0])
    t = np.array([100.0 - 0.5, 100.0, 100.0 + 0.5])
    r, v = propagate(r0, v0, t)
    ys = radar.measure(t, np.concatenate([r, v], 1))
    assert ys[1, 3] == pytest.approx((ys[2, 0] - ys[0, 0]) / 1.0, rel=1e-6)
    # the site rotates with the Earth
    R = earth_rotation(3600.0)
    xs = np.concatenate([R.T @ x[:3], np.zeros(3)])
    assert radar.measure(3600.0, xs)[0] == pytest.approx(500.0, rel=1e-6)


def test_ekf_is_consistent_over_several_passes():
    B = 20
    P0 = np.diag([1e-2] * 3 + [1e-8] * 3)  # 100 m, 0.1 m/s
    res = simulate_tracking(leo_truth_state(), P0, 8 * 3600.0, model=ForceModel("j2", drag=True),
                            Q=default_q(1e-9), n_runs=B, seed=1)
    tm = res.times[res.measured]
    assert np.sum(np.diff(tm) > 600) + 1 >= 4  # several passes
    nees = res.nees()[res.measured].mean(1)
    lo, hi = chi2.ppf([0.005, 0.995], 6 * B) / B
    inside = np.mean((nees > lo) & (nees < hi))
    assert inside >= 0.9, (inside, nees.min(), nees.max())
    err = np.linalg.norm(res.truth[..., :3] - res.estimate[..., :3], axis=-1)
    rel = err / np.linalg.norm(res.truth[..., :3], axis=-1)
    assert rel.max() < 0.01
    # tracking shrinks the error below its initial size
    assert err[-1].mean() < err[0].mean()


def test_bad_inputs():
    with pytest.raises(ValueError, match="sigma"):
        Radar(sigma_range=0.0)
    with pytest.raises(ValueError, match="n_runs"):
        simulate_tracking(leo_truth_state(), np.eye(6), 100.0, n_runs=0)
    with pytest.raises(ValueError, match="sigma_acc"):
        default_q(-1.0)
