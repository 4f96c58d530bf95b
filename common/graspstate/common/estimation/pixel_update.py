"""The visual update (Pfanne et al., Sec. III-C, Eq. 21-25): pixel measurements of object points.

A feature is a pair ``(p, x_O)``: a pixel ``p`` (OpenCV convention, px) in the image of one
camera and the object point ``x_O`` (m, in O) seen there. The measurement is
``z = p = pi(K, X_CP X_PO x_O) + noise`` with ``noise ~ N(0, sigma_px^2 I_2)``; its rows
``H = (d pi / d delta_pose, 0, d pi / d c)`` come from
:meth:`graspstate.common.vision.camera.PinholeCamera.projection_jacobian` (joint biases do not
enter a pixel) and, for a camera whose extrinsics are states, from
:func:`graspstate.common.estimation.camera_states.extrinsic_jacobian` (the camera then projects
as corrected by them). A camera whose ``X_PC`` comes from a calibration a few millimetres off
makes errors of a few pixels that are the same in every image: either its states estimate them
(the default) or ``sigma_px`` has to cover them, not only the detector's sub-pixel noise.

Per feature, a Mahalanobis gate on its 2x2 innovation block (``gate_nis``, chi-square with 2
degrees of freedom) rejects wrong matches; features that do not project into the image at the
estimate are not used either. An image with fewer than ``min_features`` left is skipped whole
(a handful of pixels from one small tag pin the pose in directions the gate cannot check). The
update is iterated (IEKF, ``iterations``): the projection is nonlinear enough that a 1 cm error
seen from 30 cm needs a relinearisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common.estimation import ekf
from graspstate.common.estimation.camera_states import corrected_camera, extrinsic_jacobian
from graspstate.common.vision.camera import PinholeCamera

F64 = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class PixelUpdateConfig:
    """How pixel features are fused (module docstring)."""

    sigma_px: float = 6.0  # std of a feature's pixel (px): detector noise and calibration error
    gate_nis: float = 13.8  # chi-square(2) at 0.999: a feature this far from its prediction is out
    min_features: int = 4  # fewer left after the gate: the image is skipped
    iterations: int = 3  # IEKF relinearisations at most
    iterate_tol_m: float = 1e-4  # stop iterating when the update moves the pose less than this
    eig_floor: float = 1e-12

    def __post_init__(self) -> None:
        for name in ("sigma_px", "gate_nis", "iterate_tol_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"PixelUpdateConfig.{name} = {getattr(self, name)}: expected > 0")
        if self.min_features < 1 or self.iterations < 1:
            raise ValueError("PixelUpdateConfig: min_features and iterations must be >= 1")


class PixelUpdateResult(NamedTuple):
    """The corrected state and, per feature, whether it was fused and its NIS (NaN: did not
    project). ``skipped`` says why the whole image was not fused (None: it was)."""

    state: ekf.EkfState
    used: NDArray[np.bool_]
    nis: F64
    nis_fused: float
    rows_fused: int
    skipped: str | None


def _rows(state: ekf.EkfState, camera: PinholeCamera, points_O: F64,
          ) -> tuple[F64, F64, NDArray[np.bool_]]:
    """Predicted pixels (n, 2), the rows d pixel / d delta (n, 2, 6+m+6k), and which project.
    A camera whose extrinsics are states is used as corrected by them, and its rows get the
    pixels' Jacobian with respect to its correction (:mod:`camera_states`)."""
    block = state.camera_block(camera.camera_id)
    seen_by = camera
    if block is not None:
        c = state.camera_err[block - 6 - state.m: block - state.m]
        seen_by = corrected_camera(camera, c)
    uv, _ = seen_by.project(state.X_PO, points_O)
    visible = seen_by.in_image(uv)
    H = np.zeros((len(points_O), 2, state.P.shape[0]))
    H[:, :, :6] = seen_by.projection_jacobian(state.X_PO, points_O)
    if block is not None:
        H[:, :, block:block + 6] = extrinsic_jacobian(seen_by, c, state.X_PO, points_O)
    return uv, H, visible


def _fit(prior: ekf.EkfState, camera: PinholeCamera, z: F64, pts: F64, used: NDArray[np.bool_],
         var: float, config: PixelUpdateConfig) -> tuple[ekf.EkfState, float, int] | None:
    """The iterated update of ``prior`` with the features ``used``: state, NIS, rows."""
    at, state = prior, prior
    nis_fused, rows = 0.0, 0
    for _ in range(config.iterations):
        uv, H, _ = _rows(at, camera, pts[used])
        # innovation at the prior, linearised at the iterate (IEKF)
        r = ((z[used] - uv) - H @ ekf.state_delta(at, prior)).reshape(-1)
        Hs = H.reshape(-1, H.shape[2])
        PHt = prior.P @ Hs.T
        S = Hs @ PHt
        S[np.diag_indices_from(S)] += var
        corrected = ekf.correct(prior, Hs, r, S, PHt, np.full(len(r), var), config.eig_floor)
        if corrected is None:
            return None
        new, nis_fused = corrected
        rows = len(r)
        moved = np.linalg.norm(ekf.state_delta(state, new)[:3])
        state = new
        if moved < config.iterate_tol_m:
            break
        at = new.with_covariance_of(prior)
    return state, nis_fused, rows


def _block_nis(r: F64, S: F64) -> F64:
    """``r_i^T S_i^-1 r_i`` per feature: r (n, 2), S (n, 2, 2)."""
    return np.einsum("nk,nkl,nl->n", r, np.linalg.inv(S), r)


def pixel_update(prior: ekf.EkfState, camera: PinholeCamera, pixels_px: ArrayLike,
                 points_O: ArrayLike, config: PixelUpdateConfig = PixelUpdateConfig(),
                 sigma_px: float | None = None) -> PixelUpdateResult:
    """Fuse features ``(pixels_px[i], points_O[i])`` (n, 2) px and (n, 3) m seen by ``camera``
    into ``prior``; ``sigma_px`` replaces ``config.sigma_px`` (e.g. the feature set's own).

    Gating, in two stages: each feature's innovation at the prior (absurd values), then, since a
    wide prior lets a wrong match through, each fused feature's residual at the posterior
    against its covariance ``R - H P+ H^T``: the worst one above the gate is dropped and the
    update redone, until none is (or too few are left).
    """
    z = np.atleast_2d(np.asarray(pixels_px, dtype=float)).reshape(-1, 2)
    pts = np.atleast_2d(np.asarray(points_O, dtype=float)).reshape(-1, 3)
    n = len(z)
    if len(pts) != n:
        raise ValueError(f"{n} pixels but {len(pts)} object points")
    var = (config.sigma_px if sigma_px is None else float(sigma_px)) ** 2
    nis = np.full(n, np.nan)
    none = np.zeros(n, dtype=bool)
    if n < config.min_features:
        return PixelUpdateResult(prior, none, nis, 0.0, 0, f"{n} features < {config.min_features}")
    uv, H, visible = _rows(prior, camera, pts)
    ok = visible & np.isfinite(z - uv).all(axis=1)
    S = np.einsum("nkj,jl,nml->nkm", H, prior.P, H) + var * np.eye(2)
    nis[ok] = _block_nis((z - uv)[ok], S[ok])
    used = ok & (nis <= config.gate_nis)
    while True:
        if used.sum() < config.min_features:
            return PixelUpdateResult(prior, none, nis, 0.0, 0,
                                     f"{int(used.sum())} features pass the gate "
                                     f"< {config.min_features}")
        fit = _fit(prior, camera, z, pts, used, var, config)
        if fit is None:
            return PixelUpdateResult(prior, none, nis, 0.0, 0, "not finite")
        state, nis_fused, rows = fit
        uv, H, _ = _rows(state, camera, pts)
        HPH = np.einsum("nkj,jl,nml->nkm", H, state.P, H)
        # a fused feature's residual has covariance R - H P+ H^T (kept positive for few rows)
        C = np.where(used[:, None, None], var * np.eye(2) - HPH, var * np.eye(2) + HPH)
        C[:, [0, 1], [0, 1]] = np.maximum(C[:, [0, 1], [0, 1]], 0.05 * var)
        post = np.full(n, np.nan)
        post[ok] = _block_nis((z - uv)[ok], C[ok])
        worst = np.where(used, post, -np.inf).argmax()
        if post[worst] <= config.gate_nis:
            return PixelUpdateResult(state, used, nis, nis_fused, rows, None)
        used = used.copy()
        used[worst] = False
        nis[worst] = max(nis[worst], post[worst])  # reported as the reason it was left out
