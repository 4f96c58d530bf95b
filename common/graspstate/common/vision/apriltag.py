"""AprilTag detection with Debian's libapriltag (``libapriltag.so.3``, package ``libapriltag3``).

Why ctypes: Debian 12's ``python3-apriltag`` is built against NumPy 1 and does not import beside
NumPy 2, so :mod:`graspstate.common.vision._libapriltag` binds the C library directly (struct
layout and its checks are described there). The library is loaded on the first use, so importing
this module never fails; a missing library raises :class:`AprilTagLibraryError` (an ImportError)
naming the Debian package ``libapriltag3``.

Pixel coordinates: OpenCV's, as ``K`` in :class:`~graspstate.common.messages.CameraInfo`: the
centre of pixel ``(col, row)`` is at ``(u, v) = (col, row)``. libapriltag puts pixel centres at
``+0.5`` (its origin is the top-left corner of the first pixel): detections are shifted by half a
pixel (measured: the edges of a pasted tag come out 0.5 px off otherwise).

Corner order: libapriltag's. Corner ``i`` is the image of the ideal tag point ``(-1, +1)``,
``(+1, +1)``, ``(+1, -1)``, ``(-1, -1)`` in the tag frame T (x right, y down on the printed tag,
z into the object; see :mod:`graspstate.common.frames`): bottom-left, bottom-right, top-right,
top-left of the printed tag, counter-clockwise as seen in the image. An object model's
``corners_O`` are in the same order.
"""

from __future__ import annotations

import ctypes
import math
import threading
import weakref
from dataclasses import dataclass
from types import TracebackType

import numpy as np
from numpy.typing import ArrayLike, NDArray

from graspstate.common import frames
from graspstate.common.vision import _libapriltag as capi
from graspstate.common.vision._libapriltag import (
    DEBIAN_PACKAGE,
    FAMILIES,
    SONAME,
    AprilTagLibraryError,
    load_library,
)

__all__ = ["DEBIAN_PACKAGE", "FAMILIES", "MIN_QUAD_IMAGE_PX", "SONAME", "AprilTagDetector",
           "AprilTagLibraryError", "TagDetection", "load_library", "tag_image", "tag_pose_pnp"]

F64 = NDArray[np.float64]

# libapriltag puts the centre of pixel (col, row) at (col + 0.5, row + 0.5); OpenCV at (col, row).
_PIXEL_SHIFT = -0.5
# libapriltag 3.3.0 crashes (segfault in its quad thresholding) on images with fewer than 3 rows
# after decimation, and for some shapes up to 10 rows at quad_decimate 1.5. An image smaller than
# this many quad-image pixels on a side cannot hold a decodable tag anyway (10 cells with the
# quiet zone, >= 2 px per cell): detect() returns no tags for it without calling the library.
MIN_QUAD_IMAGE_PX = 16


@dataclass(frozen=True, eq=False)
class TagDetection:
    """One detected tag, in OpenCV pixel coordinates (see the module docstring).

    ``corners_px`` (4, 2) are in libapriltag's order: the images of the tag points (-1, +1),
    (+1, +1), (+1, -1), (-1, -1) in T (bottom-left, bottom-right, top-right, top-left of the
    printed tag). ``homography`` (3, 3) maps ideal tag points ``(x, y, 1)``, ``x, y`` in
    [-1, 1] along T's axes, to homogeneous pixels. ``decision_margin`` is libapriltag's decoding
    quality (mean intensity distance of the bits from the threshold); ``hamming`` the number of
    bits it corrected."""

    family: str
    tag_id: int
    hamming: int
    decision_margin: float
    center_px: F64
    corners_px: F64
    homography: F64


def _readonly(a: np.ndarray) -> F64:
    a.setflags(write=False)
    return a


def _as_image(gray: object) -> NDArray[np.uint8]:
    if not isinstance(gray, np.ndarray):
        raise ValueError(f"argument `gray` is a {type(gray).__name__}, expected a numpy array")
    if gray.ndim != 2:
        raise ValueError(f"argument `gray` has shape {gray.shape}, expected (H, W)")
    if gray.dtype != np.uint8:
        raise ValueError(f"argument `gray` has dtype {gray.dtype}, expected uint8")
    if gray.size == 0:
        raise ValueError(f"argument `gray` is empty (shape {gray.shape})")
    if max(gray.shape) >= 1 << 30:
        raise ValueError(f"argument `gray` has shape {gray.shape}, too large for libapriltag")
    return np.ascontiguousarray(gray)  # copies only when rows are not contiguous


class AprilTagDetector:
    """A libapriltag detector for one tag family; reusable across images, not re-entrant (calls
    to :meth:`detect` from several threads are serialised).

    ``quad_decimate`` (>= 1) detects quads on an image decimated by that factor (faster, less
    precise corners); ``quad_sigma`` blurs (> 0) or sharpens (< 0) that image first (px);
    ``refine_edges`` snaps the quad edges to strong gradients; ``decode_sharpening`` sharpens the
    bit samples; ``max_hamming`` (0..2) is the number of bit errors corrected (libapriltag's
    default 2 builds a decode table of about 36 MB for tag36h11).

    Frees its C objects on :meth:`close`, on leaving a ``with`` block, or when garbage collected;
    closing twice is harmless."""

    def __init__(self, family: str = "tag36h11", *, quad_decimate: float = 1.0,
                 quad_sigma: float = 0.0, nthreads: int = 1, refine_edges: bool = True,
                 decode_sharpening: float = 0.25, max_hamming: int = 2) -> None:
        if family not in FAMILIES:
            raise ValueError(f"argument `family` is {family!r}, expected one of "
                             f"{', '.join(FAMILIES)}")
        if not (math.isfinite(quad_decimate) and quad_decimate >= 1.0):
            raise ValueError(f"argument `quad_decimate` is {quad_decimate}, expected >= 1")
        if not math.isfinite(quad_sigma):
            raise ValueError(f"argument `quad_sigma` is {quad_sigma}, expected a finite number")
        if isinstance(nthreads, bool) or not isinstance(nthreads, int) or nthreads < 1:
            raise ValueError(f"argument `nthreads` is {nthreads!r}, expected an integer >= 1")
        if not (math.isfinite(decode_sharpening) and decode_sharpening >= 0.0):
            raise ValueError(f"argument `decode_sharpening` is {decode_sharpening}, "
                             "expected >= 0")
        if max_hamming not in (0, 1, 2) or isinstance(max_hamming, bool):
            raise ValueError(f"argument `max_hamming` is {max_hamming!r}, expected 0, 1 or 2")
        self.family = family
        self._quad_decimate = float(quad_decimate)
        # libapriltag blurs the quad image in place, which is the caller's image when it is not
        # decimated: detect() then hands it a copy.
        self._copy_input = quad_sigma != 0.0 and quad_decimate <= 1.0
        self._lock = threading.Lock()
        self._lib = lib = load_library()
        create_family, destroy_family = capi.family_functions(lib, family)
        td, fam = lib.apriltag_detector_create(), create_family()
        if not td or not fam:
            raise MemoryError("libapriltag could not allocate a detector")
        self._td, self._fam = td, fam
        self._fam_addr = ctypes.addressof(fam.contents)
        self._finalizer = weakref.finalize(self, capi.free, lib, td, fam, destroy_family)
        capi.check_layout(td, fam, family)
        d = td.contents
        d.nthreads = nthreads
        d.quad_decimate = quad_decimate
        d.quad_sigma = quad_sigma
        d.refine_edges = bool(refine_edges)
        d.decode_sharpening = decode_sharpening
        lib.apriltag_detector_add_family_bits(td, fam, max_hamming)

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        """Free the C detector and family (idempotent)."""
        with self._lock:
            self._finalizer()

    def __enter__(self) -> AprilTagDetector:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def detect(self, gray: np.ndarray) -> list[TagDetection]:
        """Tags in the grey image ``gray`` (H, W) uint8, ordered by id. Raises ValueError for a
        non-2-D, non-uint8 or empty image; copies a non-contiguous one. An image with a side
        under ``MIN_QUAD_IMAGE_PX * quad_decimate`` px has no tags (see MIN_QUAD_IMAGE_PX)."""
        img = _as_image(gray)
        if min(img.shape) < math.ceil(MIN_QUAD_IMAGE_PX * self._quad_decimate):
            return []
        if self._copy_input and img is gray:
            img = img.copy()
        h, w = img.shape
        im = capi.ImageU8(w, h, img.strides[0], img.ctypes.data_as(ctypes.POINTER(ctypes.c_uint8)))
        with self._lock:
            if self.closed:
                raise RuntimeError("the AprilTagDetector is closed")
            zarr = self._lib.apriltag_detector_detect(self._td, ctypes.byref(im))
            if not zarr:
                raise MemoryError("libapriltag returned no detection array")
            try:
                return self._read(zarr.contents)
            finally:
                self._lib.apriltag_detections_destroy(zarr)

    def _read(self, z: capi.ZArray) -> list[TagDetection]:
        if z.el_sz != ctypes.sizeof(capi.DetectionP) or z.size < 0:
            raise RuntimeError(f"libapriltag returned a detection array with el_sz={z.el_sz}, "
                               f"size={z.size}: struct layout mismatch")
        if z.size == 0:
            return []
        # Homogeneous pixel shift from libapriltag's coordinates to OpenCV's.
        S = np.array([[1.0, 0.0, _PIXEL_SHIFT], [0.0, 1.0, _PIXEL_SHIFT], [0.0, 0.0, 1.0]])
        out = []
        for ptr in (capi.DetectionP * z.size).from_address(z.data):
            d = ptr.contents
            if ctypes.addressof(d.family.contents) != self._fam_addr or not d.H:
                raise RuntimeError("libapriltag detection does not point to this detector's "
                                   "family: struct layout mismatch")
            m = d.H.contents
            if (m.nrows, m.ncols) != (3, 3):
                raise RuntimeError(f"libapriltag homography is {m.nrows}x{m.ncols}, not 3x3")
            H = np.ctypeslib.as_array(
                (ctypes.c_double * 9).from_address(ctypes.addressof(m) + capi.Matd.data.offset))
            out.append(TagDetection(
                family=self.family, tag_id=int(d.id), hamming=int(d.hamming),
                decision_margin=float(d.decision_margin),
                center_px=_readonly(np.array(d.c, dtype=float) + _PIXEL_SHIFT),
                corners_px=_readonly(np.array(d.p, dtype=float) + _PIXEL_SHIFT),
                homography=_readonly(S @ H.reshape(3, 3))))
        return out


def tag_image(tag_id: int, family: str = "tag36h11", px_per_cell: int = 1) -> NDArray[np.uint8]:
    """The printed tag ``tag_id`` as libapriltag draws it (the official tag images), with its
    white quiet zone: ``(n k, n k)`` uint8 for ``n`` cells (10 for tag36h11) of ``k =
    px_per_cell`` px. Row 0 is the top of the printed tag, so the tag frame T has x along the
    columns and y down the rows. (OpenCV 5.1's ``cv2.aruco`` APRILTAG_36h11 markers are this image
    rotated by 180 degrees: their corners come out two places round from libapriltag's order.)"""
    if family not in FAMILIES:
        raise ValueError(f"argument `family` is {family!r}, expected one of {', '.join(FAMILIES)}")
    if isinstance(px_per_cell, bool) or not isinstance(px_per_cell, int) or px_per_cell < 1:
        raise ValueError(f"argument `px_per_cell` is {px_per_cell!r}, expected an integer >= 1")
    lib = load_library()
    create_family, destroy_family = capi.family_functions(lib, family)
    fam = create_family()
    if not fam:
        raise MemoryError("libapriltag could not allocate a tag family")
    try:
        ncodes = int(fam.contents.ncodes)
        if isinstance(tag_id, bool) or not isinstance(tag_id, int | np.integer) \
                or not 0 <= tag_id < ncodes:
            raise ValueError(f"argument `tag_id` is {tag_id!r}, expected 0..{ncodes - 1} "
                             f"for {family}")
        im_p = lib.apriltag_to_image(fam, int(tag_id))
        try:
            im = im_p.contents
            rows = np.ctypeslib.as_array(im.buf, shape=(im.height, im.stride))
            cells = rows[:, :im.width].copy()
        finally:
            capi.free_image(im_p)
    finally:
        destroy_family(fam)
    return np.repeat(np.repeat(cells, px_per_cell, axis=0), px_per_cell, axis=1)


# ---------------------------------------------------------------------------------------------
# Pose of a tag from its corners (the future `vision-pnp` baseline)
# ---------------------------------------------------------------------------------------------

def _tag_frame(corners_O: F64) -> tuple[F64, F64]:
    """``X_OT`` and the corners in T (4, 3) of the square tag whose corners (4, 3) in O are given
    in libapriltag's order; ValueError unless they form a square."""
    c0, c1, c2, c3 = corners_O
    x = 0.5 * ((c1 - c0) + (c2 - c3))  # s along x_T
    y = 0.5 * ((c0 - c3) + (c1 - c2))  # s along y_T
    s = float(np.linalg.norm(x))
    if s <= 0.0:
        raise ValueError("argument `corners_O` is degenerate")
    R = np.column_stack([x / s, y / s, np.cross(x, y) / s**2])
    X_OT = frames.pose(R, corners_O.mean(axis=0))
    h = 0.5 * s
    square_T = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    if (abs(np.linalg.norm(y) - s) > 1e-3 * s or abs(x @ y) > 1e-3 * s * s
            or np.max(np.abs(frames.transform_points(X_OT, square_T) - corners_O)) > 1e-3 * s):
        raise ValueError("argument `corners_O` is not a square in libapriltag's corner order")
    return X_OT, square_T


def tag_pose_pnp(det: TagDetection, corners_O: ArrayLike, K: ArrayLike,
                 distortion: ArrayLike | None = None) -> F64:
    """``X_CO`` (4, 4): the object's pose in the camera frame C from one tag's four corners.

    ``corners_O`` (4, 3, m) are the tag's corners in O in the detection's order (an object
    model's ``TagDefinition.corners_O``), ``K`` (3, 3) the intrinsics (px), ``distortion`` the
    OpenCV coefficients (none by default). Solved with OpenCV's IPPE for squares in the tag's own
    frame, then refined by Levenberg-Marquardt on the reprojection error. Planar PnP of a small
    tag can flip between two poses when seen nearly frontally: IPPE returns the one with the
    smaller reprojection error. Needs OpenCV (the ``vision`` extra); detection does not."""
    import cv2  # here, not at the top: the robot-PC install has no OpenCV

    corners_O = np.asarray(corners_O, dtype=float)
    K = np.asarray(K, dtype=float)
    if corners_O.shape != (4, 3) or not np.all(np.isfinite(corners_O)):
        raise ValueError(f"argument `corners_O` has shape {corners_O.shape}, "
                         "expected finite (4, 3)")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        raise ValueError(f"argument `K` has shape {K.shape}, expected finite (3, 3)")
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, dtype=float)
    X_OT, square_T = _tag_frame(corners_O)
    pixels = np.ascontiguousarray(det.corners_px, dtype=float).reshape(4, 1, 2)
    ok, rvec, tvec = cv2.solvePnP(square_T, pixels, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ValueError(f"solvePnP found no pose for tag {det.tag_id}")
    rvec, tvec = cv2.solvePnPRefineLM(square_T, pixels, K, dist, rvec, tvec)
    X_CT = frames.pose(cv2.Rodrigues(rvec)[0], tvec.ravel())
    return X_CT @ frames.inverse(X_OT)
