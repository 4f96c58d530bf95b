"""The ctypes mirror of libapriltag 3.3.0 (``libapriltag.so.3``, Debian package ``libapriltag3``).

Private to :mod:`graspstate.common.vision.apriltag`, which holds the public API. The structs mirror
``apriltag.h``, ``common/image_types.h``, ``common/zarray.h`` and ``common/matd.h`` of apriltag
3.3.0 (Debian 12: 3.3.0-1+b1); the offsets in the comments are those ``offsetof`` gives with the
real headers on x86-64. Only the shared library is needed at run time (not ``libapriltag-dev``).
:func:`check_layout` reads a fresh detector and family back against the values
``apriltag_detector_create`` and the family constructors set, so a library with another layout
fails loudly instead of corrupting memory.
"""

from __future__ import annotations

import ctypes
import math
import re
import threading
from collections.abc import Callable
from typing import Any

SONAME = "libapriltag.so.3"
DEBIAN_PACKAGE = "libapriltag3"
FAMILIES: tuple[str, ...] = (
    "tag36h11", "tag36h10", "tag25h9", "tag16h5", "tagCircle21h7", "tagCircle49h12",
    "tagCustom48h12", "tagStandard41h12", "tagStandard52h13",
)


class AprilTagLibraryError(ImportError):
    """libapriltag cannot be loaded, or its structs are not laid out as this module mirrors."""


class ImageU8(ctypes.Structure):
    """``image_u8_t`` (common/image_types.h), 24 bytes."""

    _fields_ = (
        ("width", ctypes.c_int32),  # 0
        ("height", ctypes.c_int32),  # 4
        ("stride", ctypes.c_int32),  # 8, bytes per row
        ("buf", ctypes.POINTER(ctypes.c_uint8)),  # 16
    )


class ZArray(ctypes.Structure):
    """``zarray_t`` (common/zarray.h), 24 bytes."""

    _fields_ = (
        ("el_sz", ctypes.c_size_t),  # 0
        ("size", ctypes.c_int),  # 8
        ("alloc", ctypes.c_int),  # 12
        ("data", ctypes.c_void_p),  # 16
    )


class Matd(ctypes.Structure):
    """``matd_t`` (common/matd.h): a header of 8 bytes then ``double data[]`` (row-major)."""

    _fields_ = (
        ("nrows", ctypes.c_uint),  # 0
        ("ncols", ctypes.c_uint),  # 4
        ("data", ctypes.c_double * 0),  # 8, flexible array member
    )


class Family(ctypes.Structure):
    """``apriltag_family_t`` (apriltag.h), 72 bytes."""

    _fields_ = (
        ("ncodes", ctypes.c_uint32),  # 0
        ("codes", ctypes.POINTER(ctypes.c_uint64)),  # 8
        ("width_at_border", ctypes.c_int),  # 16
        ("total_width", ctypes.c_int),  # 20
        ("reversed_border", ctypes.c_bool),  # 24
        ("nbits", ctypes.c_uint32),  # 28
        ("bit_x", ctypes.POINTER(ctypes.c_uint32)),  # 32
        ("bit_y", ctypes.POINTER(ctypes.c_uint32)),  # 40
        ("h", ctypes.c_uint32),  # 48
        ("name", ctypes.c_char_p),  # 56
        ("impl", ctypes.c_void_p),  # 64
    )


class QuadThreshParams(ctypes.Structure):
    """``struct apriltag_quad_thresh_params`` (apriltag.h), 28 bytes."""

    _fields_ = (
        ("min_cluster_pixels", ctypes.c_int),  # 0
        ("max_nmaxima", ctypes.c_int),  # 4
        ("critical_rad", ctypes.c_float),  # 8
        ("cos_critical_rad", ctypes.c_float),  # 12
        ("max_line_fit_mse", ctypes.c_float),  # 16
        ("min_white_black_diff", ctypes.c_int),  # 20
        ("deglitch", ctypes.c_int),  # 24
    )


class Detector(ctypes.Structure):
    """``apriltag_detector_t`` (apriltag.h), 136 bytes; allocated by the library only."""

    _fields_ = (
        ("nthreads", ctypes.c_int),  # 0
        ("quad_decimate", ctypes.c_float),  # 4
        ("quad_sigma", ctypes.c_float),  # 8
        ("refine_edges", ctypes.c_bool),  # 12
        ("decode_sharpening", ctypes.c_double),  # 16
        ("debug", ctypes.c_bool),  # 24
        ("qtp", QuadThreshParams),  # 28
        ("tp", ctypes.c_void_p),  # 56, timeprofile_t *
        ("nedges", ctypes.c_uint32),  # 64
        ("nsegments", ctypes.c_uint32),  # 68
        ("nquads", ctypes.c_uint32),  # 72
        ("tag_families", ctypes.POINTER(ZArray)),  # 80
        ("wp", ctypes.c_void_p),  # 88, workerpool_t *
        ("mutex", ctypes.c_byte * 40),  # 96, pthread_mutex_t (glibc x86-64); never touched here
    )


class Detection(ctypes.Structure):
    """``apriltag_detection_t`` (apriltag.h), 112 bytes."""

    _fields_ = (
        ("family", ctypes.POINTER(Family)),  # 0, not owned by the detection
        ("id", ctypes.c_int),  # 8
        ("hamming", ctypes.c_int),  # 12
        ("decision_margin", ctypes.c_float),  # 16
        ("H", ctypes.POINTER(Matd)),  # 24, 3x3, ideal tag (x, y, 1) -> pixels
        ("c", ctypes.c_double * 2),  # 32
        ("p", (ctypes.c_double * 2) * 4),  # 48
    )


DetectorP = ctypes.POINTER(Detector)
FamilyP = ctypes.POINTER(Family)
ZArrayP = ctypes.POINTER(ZArray)
DetectionP = ctypes.POINTER(Detection)

_LIBS: dict[str, ctypes.CDLL] = {}
_LIBC = ctypes.CDLL(None)  # the process's C library (glibc), whose malloc libapriltag uses
_LIBC.free.restype, _LIBC.free.argtypes = None, [ctypes.c_void_p]
_LOAD_LOCK = threading.Lock()


def load_library(name: str = SONAME) -> ctypes.CDLL:
    """The loaded libapriltag (cached) with its prototypes declared.

    Raises :class:`AprilTagLibraryError` (an ImportError) naming the Debian package when the
    library cannot be loaded."""
    with _LOAD_LOCK:
        if name in _LIBS:
            return _LIBS[name]
        try:
            lib = ctypes.CDLL(name)
            lib.apriltag_detector_create.restype = DetectorP
            lib.apriltag_detector_create.argtypes = []
            lib.apriltag_detector_add_family_bits.restype = None
            lib.apriltag_detector_add_family_bits.argtypes = [DetectorP, FamilyP, ctypes.c_int]
            lib.apriltag_detector_destroy.restype = None
            lib.apriltag_detector_destroy.argtypes = [DetectorP]
            lib.apriltag_detector_detect.restype = ZArrayP
            lib.apriltag_detector_detect.argtypes = [DetectorP, ctypes.POINTER(ImageU8)]
            lib.apriltag_detections_destroy.restype = None
            lib.apriltag_detections_destroy.argtypes = [ZArrayP]
            lib.apriltag_to_image.restype = ctypes.POINTER(ImageU8)
            lib.apriltag_to_image.argtypes = [FamilyP, ctypes.c_int]
        except (OSError, AttributeError) as e:
            raise AprilTagLibraryError(
                f"cannot load the AprilTag library {name} ({e}); install the Debian package "
                f"{DEBIAN_PACKAGE} (apt-get install {DEBIAN_PACKAGE})") from e
        _LIBS[name] = lib
        return lib


def free_image(im: object) -> None:
    """Free an ``image_u8_t`` the library allocated (``apriltag_to_image``). libapriltag.so.3
    keeps its ``image_u8_destroy`` private (libapriltag-utils.so.3 exports a copy); that function
    is ``free(im->buf); free(im)`` with the C library's allocator, which is what this does."""
    if im:
        _LIBC.free(im.contents.buf)  # type: ignore[attr-defined]
        _LIBC.free(im)


def family_functions(lib: ctypes.CDLL, family: str) -> tuple[Callable[[], Any],
                                                               Callable[[Any], None]]:
    """``{family}_create`` and ``{family}_destroy`` with their prototypes (``create`` returns a
    ``FamilyP``; typed ``Any`` as ctypes pointer types are not expressible statically)."""
    try:
        create, destroy = getattr(lib, f"{family}_create"), getattr(lib, f"{family}_destroy")
    except AttributeError as e:
        raise AprilTagLibraryError(f"{SONAME} has no tag family {family} ({e})") from e
    create.restype, create.argtypes = FamilyP, []
    destroy.restype, destroy.argtypes = None, [FamilyP]
    return create, destroy


def check_layout(td: object, fam: object, family: str) -> None:
    """Fail unless a fresh detector and family read back as apriltag 3.3.0 creates them
    (``apriltag_detector_create`` and the family's ``*_create``): a layout mismatch shows up
    here, before the library is handed anything."""
    d, f = td.contents, fam.contents  # type: ignore[attr-defined]
    q = d.qtp
    bits, h = (int(g) for g in re.search(r"(\d+)h(\d+)$", family).groups())  # type: ignore[union-attr]
    problems = [name for name, ok in (
        ("nthreads", d.nthreads == 1),
        ("quad_decimate", d.quad_decimate == 2.0),
        ("quad_sigma", d.quad_sigma == 0.0),
        ("refine_edges", d.refine_edges is True),
        ("decode_sharpening", d.decode_sharpening == 0.25),
        ("debug", d.debug is False),
        ("qtp.min_cluster_pixels", q.min_cluster_pixels == 5),
        ("qtp.max_nmaxima", q.max_nmaxima == 10),
        ("qtp.cos_critical_rad", abs(q.cos_critical_rad - math.cos(math.radians(10.0))) < 1e-6),
        ("qtp.max_line_fit_mse", q.max_line_fit_mse == 10.0),
        ("qtp.min_white_black_diff", q.min_white_black_diff == 5),
        ("qtp.deglitch", q.deglitch == 0),
        ("tp", bool(d.tp)),
        ("wp", not d.wp),
        ("tag_families", bool(d.tag_families)
         and d.tag_families.contents.el_sz == ctypes.sizeof(ctypes.c_void_p)
         and d.tag_families.contents.size == 0),
        ("family.name", f.name == family.encode()),
        ("family.nbits", f.nbits == bits),
        ("family.h", f.h == h),
        ("family.ncodes", 0 < f.ncodes < 65536),
        ("family.impl", not f.impl),
    ) if not ok]
    if problems:
        raise AprilTagLibraryError(
            f"{SONAME} does not have the struct layout of apriltag 3.3.0 that this binding "
            f"mirrors (fields read wrong: {', '.join(problems)}); check the installed version "
            f"of {DEBIAN_PACKAGE}")


def free(lib: ctypes.CDLL, td: object, fam: object, destroy_family: Callable) -> None:
    # The detector first: destroying it releases the family's decode table.
    lib.apriltag_detector_destroy(td)
    destroy_family(fam)
