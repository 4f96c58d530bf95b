"""Extracted features (Pfanne et al., Sec. III-C): the real image matched against the virtual view.

Five steps, per image:

1. the virtual view of the estimate (:mod:`graspstate.common.vision.render`);
2. Canny edges of the real and of the virtual image (the real image's thresholds from its own
   gradient statistics, since its exposure varies);
3. Harris corners of both edge images; a virtual corner counts only on the object (object
   pixels within ``corner_object_px``, no hand pixel within ``corner_hand_px``: a hand/object
   boundary is not a point of the object);
4. the contour piece around each virtual corner (its edge pixels within ``piece_radius_px``, with
   their orientation in ``orientation_bins``, mod pi since the contrast may flip) is scored
   against the real edge image at every offset within ``search_radius_px`` by an oriented
   chamfer score (the mean distance of its pixels to real edges of their own orientation,
   capped at ``chamfer_cap_px``: a soft form of the translation-only generalized Hough vote).
   With ``vote_window_px`` set, the pieces' scores are averaged into one vote for the
   translation they share (what a small pose error does to a small object's image; above
   ``max_vote_px`` at its best, nothing in the image fits the drawing: no feature) and each
   piece is placed at its best offset within ``vote_window_px`` of it: a piece whose own best is
   a look-alike elsewhere (print, clutter) is placed where the others say. A placement is kept
   when its score is at most ``max_chamfer_px``, the best offset more than 3 px away (in the
   same region) scores ``min_chamfer_margin_px`` worse (a straight edge matches all along
   itself: no corner there) and, if ``corner_tolerance_px`` is set, it lands that near a real
   Harris corner;
5. RANSAC over the matches (a 2-D similarity from virtual to real pixels, ``ransac_px``): what
   a small pose error does to a small object's image; the outliers are wrong matches. With the
   vote, the pieces are then placed again, each within ``vote_window_px`` of where that
   similarity puts it (a turn of the object moves its corners apart by more than the window),
   and RANSAC runs once more.

Each inlier gives a feature: the matched real pixel and the object point under the virtual
corner (from the depth map: ``x_C = z K^-1 (u, v, 1)``, then ``x_O = X_PO^-1 X_PC x_C`` at the
estimate the view was rendered at). See-through parts are not rendered, so a transparent body
(the water bottle) yields no corner of its own; fewer than ``min_matches`` inliers: no features.
Where the viewing ray grazes the surface (:func:`surface_slant` below
``rim_from_model_slant``: a corner on a smooth outline), the depth map's point, a pixel or two
inside the outline on the surface facing the camera, would move across the outline as the
body turns about its axis while the outline itself stays: such features take the model's rim
point on the ray instead (:func:`rim_point_O`, which needs the object model). With
``min_surface_slant`` set, features below that slant are left out altogether.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from graspstate.common import frames as fr
from graspstate.common.models.objects import ObjectModel
from graspstate.common.vision.camera import PinholeCamera
from graspstate.common.vision.feature_config import ContourFeatureConfig
from graspstate.common.vision.render import RenderedView

F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]


@dataclass(slots=True)
class ExtractedFeatures:
    """Features of one image: real pixels (n, 2), object points (n, 3) m in O, the virtual
    pixels they were matched from (n, 2), and counts per step."""

    pixels_px: F64
    points_O: F64
    virtual_px: F64
    counts: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.pixels_px)


def _edges_and_orientation(gray: U8, sigma: float, thresholds: tuple[float, float] | None,
                           ) -> tuple[U8, F64]:
    import cv2

    blurred = cv2.GaussianBlur(gray, (0, 0), sigma) if sigma > 0 else gray
    gx = cv2.Sobel(blurred, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(blurred, cv2.CV_64F, 0, 1, ksize=3)
    if thresholds is None:  # from the image's own gradients: robust to its exposure
        mag = np.hypot(gx, gy)
        hi = float(np.percentile(mag, 92))
        thresholds = (0.4 * hi, hi)
    edges = cv2.Canny(blurred, thresholds[0], thresholds[1], L2gradient=True)
    return np.asarray(edges, dtype=np.uint8), np.mod(np.arctan2(gy, gx), np.pi)


def _corners(edges: U8, config: ContourFeatureConfig, mask: U8 | None = None) -> F64:
    import cv2

    found = cv2.goodFeaturesToTrack(edges, config.max_corners, config.harris_quality,
                                    config.min_corner_distance_px, mask=mask, blockSize=5,
                                    useHarrisDetector=True, k=0.04)
    return np.zeros((0, 2)) if found is None else found.reshape(-1, 2).astype(float)


def _disk_any(mask: NDArray[np.bool_], radius: int) -> NDArray[np.bool_]:
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel).astype(bool)


def _bins(theta: F64, n: int) -> NDArray[np.int64]:
    return np.floor(theta / np.pi * n).astype(np.int64) % n


def orientation_distance_maps(edges: U8, theta: F64, n_bins: int, cap_px: float,
                              ) -> NDArray[np.float32]:
    """(n_bins, H, W): the distance (px, capped at ``cap_px``) from each pixel to the nearest
    edge pixel of orientation bin ``b`` or a bin either side of it."""
    import cv2

    ys, xs = np.nonzero(edges)
    b = _bins(theta[ys, xs], n_bins)
    out = np.empty((n_bins, *edges.shape), dtype=np.float32)
    for k in range(n_bins):
        free = np.full(edges.shape, 255, dtype=np.uint8)
        near = (b == k) | (b == (k + 1) % n_bins) | (b == (k - 1) % n_bins)
        free[ys[near], xs[near]] = 0
        out[k] = np.minimum(cv2.distanceTransform(free, cv2.DIST_L2, 3), cap_px)
    return out


def chamfer_scores(piece: NDArray[np.int64], piece_bins: NDArray[np.int64],
                   dist: NDArray[np.float32], radius: int) -> F64:
    """The oriented chamfer score (px) of a contour piece's pixels (k, 2) (x, y) at every
    offset within ``radius``: (2 radius + 1, 2 radius + 1), row = y offset + radius, column =
    x offset + radius; the mean distance of its pixels to real edges of their own orientation (a
    soft form of the translation-only Hough vote, each piece pixel voting once per offset)."""
    size = 2 * radius + 1
    acc = np.zeros((size, size))
    for (x, y), b in zip(piece, piece_bins, strict=True):
        acc += dist[b, y - radius: y + radius + 1, x - radius: x + radius + 1]
    return acc / len(piece)


def best_offset(acc: F64, centre: tuple[int, int] | None = None, window_px: float = 0.0,
                ) -> tuple[F64, float, float]:
    """The offset (2,) px (x, y) of the lowest score in ``acc`` (:func:`chamfer_scores`), only
    within ``window_px`` of the cell ``centre`` (row, column) if given; its score (px) and the
    best score more than 3 px from it in the same region (a straight piece scores alike all
    along itself). Sub-pixel: the vertex of a parabola through the minimum and its neighbours,
    per axis."""
    size = acc.shape[0]
    radius = size // 2
    yy, xx = np.mgrid[0:size, 0:size]
    region = acc
    if centre is not None:
        inside = (yy - centre[0]) ** 2 + (xx - centre[1]) ** 2 <= window_px ** 2
        region = np.where(inside, acc, np.inf)
        if not inside.any():  # the centre is beyond the search region
            return np.zeros(2), np.inf, np.inf
    best = np.unravel_index(int(np.argmin(region)), acc.shape)
    far = ((yy - best[0]) ** 2 + (xx - best[1]) ** 2 > 9) & np.isfinite(region)
    second = float(region[far].min()) if far.any() else np.inf
    sub = []
    for axis, i in ((1, best[1]), (0, best[0])):
        if 0 < i < size - 1:
            idx = list(best)
            lo, hi = idx.copy(), idx.copy()
            lo[axis], hi[axis] = i - 1, i + 1
            a, b, c = acc[tuple(lo)], acc[best], acc[tuple(hi)]
            den = a - 2.0 * b + c
            sub.append(float(np.clip(0.5 * (a - c) / den, -0.5, 0.5)) if den > 1e-9 else 0.0)
        else:
            sub.append(0.0)
    offset = np.array([best[1] - radius + sub[0], best[0] - radius + sub[1]])
    return offset, float(acc[best]), second


def rim_point_O(obj: ObjectModel, X_PO: F64, camera: PinholeCamera, u: float, v: float,
                ) -> F64:
    """The point (3,) m in O where the viewing ray of pixel (u, v) grazes the object: on the ray,
    the foot of the perpendicular from the centre of the convex piece nearest the ray (coal's
    distance to a thin segment along it). On a round body's outline that is the rim point, where
    the surface turns away from the ray: turning the body about its axis moves the rim along
    the ray, not across the outline (a point taken from the depth map, a pixel or two inside the
    outline, would move across it). A polygonal piece's rim is a whole facet; the foot of the
    perpendicular picks its middle."""
    import coal

    from graspstate.common.estimation.pair_bounds import distance_request
    from graspstate.common.geometry import transform3s

    R_PC, c_P = camera.X_PC[:3, :3], camera.X_PC[:3, 3]
    d = R_PC @ (np.linalg.inv(camera.K) @ np.array([u, v, 1.0]))
    d /= np.linalg.norm(d)
    depth = max(float(d @ (X_PO[:3, 3] - c_P)), 0.05)  # the object's origin along the ray
    x = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    X_PS = fr.pose(np.column_stack([x, np.cross(d, x), d]), c_P + d * depth)
    segment, T_PS, T_PO = coal.Capsule(1e-6, depth), transform3s(X_PS), transform3s(X_PO)
    request = distance_request()
    nearest, best_d = obj.pieces[0], np.inf
    for piece in obj.pieces:
        dist = coal.distance(piece.shape, T_PO, segment, T_PS, request, coal.DistanceResult())
        if dist < best_d:
            nearest, best_d = piece, dist
    centre_P = X_PO[:3, :3] @ nearest.vertices_O.mean(axis=0) + X_PO[:3, 3]
    rim_P = c_P + d * float(d @ (centre_P - c_P))
    X_OP = fr.inverse(X_PO)
    return X_OP[:3, :3] @ rim_P + X_OP[:3, 3]


def surface_slant(view: RenderedView, Kinv: F64, iu: int, iv: int, ray: F64,
                  radius: int = 3) -> float:
    """``|n . r|`` at pixel (iu, iv) of the virtual view: ``n`` the object surface's normal there
    (the plane through the object pixels' points within ``radius``, from the depth map), ``r``
    the unit viewing ray; 1 facing the camera, near 0 where the ray grazes the surface (an
    occluding rim, whose point slides over a smooth surface as the object turns). 1.0 when
    fewer than 6 object pixels are there to fit a plane."""
    v0, u0 = max(iv - radius, 0), max(iu - radius, 0)
    depth = view.depth_m[v0: iv + radius + 1, u0: iu + radius + 1]
    mask = view.object_mask[v0: iv + radius + 1, u0: iu + radius + 1] & np.isfinite(depth)
    vs, us = np.nonzero(mask)
    if len(vs) < 6:
        return 1.0
    pix = np.column_stack([us + u0, vs + v0, np.ones(len(us))])
    pts = (pix @ Kinv.T) * depth[vs, us][:, None]
    _, _, vt = np.linalg.svd(pts - pts.mean(axis=0), full_matrices=False)
    return float(abs(vt[-1] @ ray) / np.linalg.norm(ray))


def _placed(pieces: list[tuple[F64, F64]], centres: list[tuple[int, int] | None],
            corners_r: F64 | None, cfg: ContourFeatureConfig) -> tuple[F64, F64]:
    """Virtual corners (k, 2) and where their pieces sit in the real image (k, 2), of the
    pieces whose placement passes the module's tests (step 4); each placed within
    ``vote_window_px`` of its centre cell, or anywhere for a centre ``None``."""
    src, dst = [], []
    for (c, acc), centre in zip(pieces, centres, strict=True):
        offset, score, second = best_offset(acc, centre, cfg.vote_window_px or 0.0)
        if score > cfg.max_chamfer_px or second - score < cfg.min_chamfer_margin_px:
            continue
        target = c + offset
        if corners_r is not None and (not len(corners_r) or np.min(
                np.linalg.norm(corners_r - target, axis=1)) > cfg.corner_tolerance_px):
            continue
        src.append(c)
        dst.append(target)
    return (np.array(src, dtype=np.float64).reshape(-1, 2),
            np.array(dst, dtype=np.float64).reshape(-1, 2))


def _similarity(src: F64, dst: F64, ransac_px: float) -> tuple[F64 | None, NDArray[np.bool_]]:
    """RANSAC fit of a 2-D similarity ``dst ~ M [src, 1]`` (M (2, 3), None if none) and its
    inliers (k,)."""
    import cv2

    M, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                         ransacReprojThreshold=ransac_px, maxIters=500,
                                         confidence=0.995, refineIters=0)
    keep = np.zeros(len(src), dtype=bool) if inl is None else inl.ravel().astype(bool)
    return (None if M is None else np.asarray(M, dtype=np.float64)), keep


def extract_features(real_gray: U8, view: RenderedView, camera: PinholeCamera, X_PO: F64,
                     config: ContourFeatureConfig | None = None,
                     obj: ObjectModel | None = None) -> ExtractedFeatures:
    """Match ``real_gray`` (H, W) against ``view`` rendered at ``X_PO`` (module docstring);
    ``obj``, the model the view was rendered from, is needed for ``rim_from_model_slant``."""
    cfg = config or ContourFeatureConfig()
    counts = {"virtual_corners": 0, "on_object": 0, "matched": 0, "inliers": 0, "rim": 0}
    empty = ExtractedFeatures(np.zeros((0, 2)), np.zeros((0, 3)), np.zeros((0, 2)), counts)
    if not view.object_mask.any():
        return empty
    e_virt, th_virt = _edges_and_orientation(view.gray, 0.0, cfg.canny_virtual)
    e_real, th_real = _edges_and_orientation(real_gray, cfg.blur_sigma_px, None)
    near_object = _disk_any(view.object_mask, cfg.corner_object_px)
    near_hand = _disk_any(view.hand_mask, cfg.corner_hand_px)
    allowed = (near_object & ~near_hand).astype(np.uint8) * 255
    corners_v = _corners(e_virt, cfg, allowed)
    counts["virtual_corners"] = len(corners_v)
    # real Harris corners only when matches must land near one (off by default)
    corners_r = _corners(e_real, cfg) if cfg.corner_tolerance_px is not None else None
    h, w = real_gray.shape
    r, s = cfg.piece_radius_px, cfg.search_radius_px
    ys_v, xs_v = np.nonzero(e_virt)
    pts_v = np.column_stack([xs_v, ys_v]).astype(np.int64)
    bins_v = _bins(th_virt[ys_v, xs_v], cfg.orientation_bins)
    dist = orientation_distance_maps(e_real, th_real, cfg.orientation_bins, cfg.chamfer_cap_px)
    pieces: list[tuple[F64, F64]] = []  # (corner, its chamfer scores)
    for c in corners_v:
        if not (r + s <= c[0] < w - r - s and r + s <= c[1] < h - r - s):
            continue
        counts["on_object"] += 1
        in_piece = np.abs(pts_v - c).max(axis=1) <= r
        if in_piece.sum() < 6:
            continue
        pieces.append((c, chamfer_scores(pts_v[in_piece], bins_v[in_piece], dist, s)))
    centres: list[tuple[int, int] | None] = [None] * len(pieces)
    if cfg.vote_window_px is not None and pieces:
        # the generalized Hough vote for one translation shared by all pieces (what a small
        # pose error does to a small object's image); each piece then placed near it
        votes = np.mean([acc for _, acc in pieces], axis=0)
        if cfg.max_vote_px is not None and float(votes.min()) > cfg.max_vote_px:
            return empty  # no translation fits the pieces: the object is not where it is drawn
        row, col = np.unravel_index(int(np.argmin(votes)), votes.shape)
        centres = [(int(row), int(col))] * len(pieces)
    src_a, dst_a = _placed(pieces, centres, corners_r, cfg)
    counts["matched"] = len(src_a)
    if len(src_a) < cfg.min_matches:
        return empty
    M, keep = _similarity(src_a, dst_a, cfg.ransac_px)
    if cfg.vote_window_px is not None and M is not None:
        # again, each piece near where the similarity fitted to the first placement puts it
        # (a turn of the object moves its corners apart by more than the window)
        pred = np.column_stack([np.array([c for c, _ in pieces]), np.ones(len(pieces))]) @ M.T
        centres = [(round(p[1] - c[1]) + s, round(p[0] - c[0]) + s)
                   for (c, _), p in zip(pieces, pred, strict=True)]
        src_a, dst_a = _placed(pieces, centres, corners_r, cfg)
        if len(src_a) < cfg.min_matches:
            return empty
        _, keep = _similarity(src_a, dst_a, cfg.ransac_px)
    counts["inliers"] = int(keep.sum())
    if keep.sum() < cfg.min_matches:
        return empty
    src_a, dst_a = src_a[keep], dst_a[keep]
    # object points under the virtual corners: the nearest object depth around each corner
    points_O, ok = [], []
    Kinv = np.asarray(np.linalg.inv(camera.K), dtype=np.float64)
    X_OC = fr.inverse(X_PO) @ camera.X_PC
    for u, v in src_a:
        iu, iv = round(u), round(v)
        win = view.depth_m[max(iv - 2, 0): iv + 3, max(iu - 2, 0): iu + 3]
        on_obj = view.object_mask[max(iv - 2, 0): iv + 3, max(iu - 2, 0): iu + 3]
        z = win[on_obj]
        if not len(z) or not np.isfinite(z.min()):
            ok.append(False)
            points_O.append(np.zeros(3))
            continue
        ray = Kinv @ np.array([u, v, 1.0])
        x_C = float(z.min()) * ray
        points_O.append(X_OC[:3, :3] @ x_C + X_OC[:3, 3])
        slant = (surface_slant(view, Kinv, iu, iv, ray) if cfg.min_surface_slant is not None
                 or cfg.rim_from_model_slant is not None else 1.0)
        if obj is not None and cfg.rim_from_model_slant is not None and (
                slant < cfg.rim_from_model_slant):
            points_O[-1] = rim_point_O(obj, X_PO, camera, u, v)
        rim = cfg.min_surface_slant is not None and slant < cfg.min_surface_slant
        counts["rim"] += int(rim)
        ok.append(not rim)
    sel = np.array(ok, dtype=bool)
    counts["inliers"] = int(sel.sum())
    if sel.sum() < cfg.min_matches:
        return empty
    return ExtractedFeatures(dst_a[sel], np.array(points_O)[sel], src_a[sel], counts)
