"""The visual update (graspstate.common.estimation.pixel_update): correction, consistency, gate."""

from __future__ import annotations

import numpy as np
import pytest

from graspstate.common import frames as fr
from graspstate.common.estimation import ekf
from graspstate.common.estimation.pixel_update import PixelUpdateConfig, pixel_update
from graspstate.common.vision.camera import PinholeCamera, look_at

SIGMA_POS, SIGMA_ROT = 0.010, np.radians(5.0)
SIGMA_PX = 1.0
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])




CAMERA = PinholeCamera("test", K, look_at(np.array([0.3, 0.05, 0.1]), np.zeros(3)), 640, 480)
# Two tags' corners on two faces of a 4 cm box (non-coplanar: the pose is fully observed)
POINTS_O = np.array([[0.02, y, z] for y in (-0.01, 0.01) for z in (-0.01, 0.01)]
                    + [[y, 0.02, z] for y in (-0.01, 0.01) for z in (-0.01, 0.01)]
                    + [[y, z, 0.02] for y in (-0.01, 0.01) for z in (-0.01, 0.01)])
X_TRUE = fr.pose(fr.so3_exp([0.1, -0.2, 0.3]), [0.0, 0.0, 0.0])


def _prior(X: np.ndarray) -> ekf.EkfState:
    return ekf.initial_state(0, X, 2, SIGMA_POS, SIGMA_ROT, 1e-3)


def _offset(dp_m: np.ndarray, dth_rad: np.ndarray) -> np.ndarray:
    return fr.retract(X_TRUE, np.concatenate([dp_m, dth_rad]))


def _pixels(rng: np.random.Generator, sigma: float = SIGMA_PX) -> np.ndarray:
    uv, _ = CAMERA.project(X_TRUE, POINTS_O)
    return uv + sigma * rng.normal(size=uv.shape)


def _error(X: np.ndarray) -> tuple[float, float]:
    d = fr.local_delta(X_TRUE, X)
    return float(np.linalg.norm(d[:3])), float(np.linalg.norm(d[3:]))


def test_features_remove_most_of_a_5mm_3deg_error() -> None:
    rng = np.random.default_rng(1)
    X0 = _offset(np.array([0.003, -0.003, 0.0027]), np.radians([2.0, -1.5, 1.5]))
    e0 = _error(X0)
    res = pixel_update(_prior(X0), CAMERA, _pixels(rng), POINTS_O,
                       PixelUpdateConfig(sigma_px=SIGMA_PX))
    e1 = _error(res.state.X_PO)
    assert res.skipped is None and res.used.all()
    assert e1[0] < 0.3 * e0[0] and e1[1] < 0.3 * e0[1], (e0, e1)


def test_posterior_covariance_matches_its_errors_nees() -> None:
    """Prior errors drawn from the prior covariance, pixels with the stated noise: the mean
    NEES (6-D pose) of the posterior over 300 draws lies in its 99 % band around 6."""
    rng = np.random.default_rng(7)
    cfg = PixelUpdateConfig(sigma_px=SIGMA_PX)
    nees = []
    for _ in range(300):
        d = np.concatenate([SIGMA_POS * rng.normal(size=3), SIGMA_ROT * rng.normal(size=3)])
        res = pixel_update(_prior(fr.retract(X_TRUE, d)), CAMERA, _pixels(rng), POINTS_O, cfg)
        assert res.skipped is None
        e = fr.local_delta(res.state.X_PO, X_TRUE)
        nees.append(float(e @ np.linalg.solve(res.state.P[:6, :6], e)))
    # mean of 300 chi2(6): 6 +- 2.58 * sqrt(12 / 300)
    assert abs(np.mean(nees) - 6.0) < 2.58 * np.sqrt(12 / 300), np.mean(nees)


def test_wrong_matches_are_gated_and_move_the_estimate_less_than_1_sigma() -> None:
    rng = np.random.default_rng(3)
    X0 = _offset(np.array([0.002, 0.001, -0.002]), np.radians([1.0, 0.5, -1.0]))
    cfg = PixelUpdateConfig(sigma_px=SIGMA_PX)
    good = _pixels(rng)
    clean = pixel_update(_prior(X0), CAMERA, good[4:], POINTS_O[4:], cfg)  # the right ones only
    # 4 wrong matches: the first tag's corners paired with pixels 40-60 px away
    bad = good.copy()
    bad[:4] += rng.uniform(40.0, 60.0, size=(4, 2)) * rng.choice([-1, 1], size=(4, 2))
    res = pixel_update(_prior(X0), CAMERA, bad, POINTS_O, cfg)
    assert not res.used[:4].any() and res.used[4:].all()
    assert np.all(res.nis[:4] > cfg.gate_nis)
    d = fr.local_delta(clean.state.X_PO, res.state.X_PO)
    sig = np.sqrt(np.diag(res.state.P[:6, :6]))
    assert np.all(np.abs(d) < sig), (d, sig)


def test_too_few_features_or_none_in_the_image_skip_the_image() -> None:
    rng = np.random.default_rng(4)
    prior = _prior(X_TRUE)
    cfg = PixelUpdateConfig(sigma_px=SIGMA_PX, min_features=4)
    res = pixel_update(prior, CAMERA, _pixels(rng)[:3], POINTS_O[:3], cfg)
    assert res.skipped and res.state is prior and not res.used.any()
    res = pixel_update(prior, CAMERA, np.zeros((0, 2)), np.zeros((0, 3)), cfg)
    assert res.skipped and res.state is prior
    # the object behind the camera: nothing projects, nothing is fused
    behind = fr.pose(np.eye(3), CAMERA.X_PC[:3, 3] - 0.2 * CAMERA.X_PC[:3, 2])
    res = pixel_update(_prior(behind), CAMERA, _pixels(rng), POINTS_O, cfg)
    assert res.skipped and not res.used.any()


def test_mismatched_sizes_are_an_error() -> None:
    with pytest.raises(ValueError, match="6 pixels but 5 object points"):
        pixel_update(_prior(X_TRUE), CAMERA, np.zeros((6, 2)), np.zeros((5, 3)))
