"""Offscreen rendering: the head camera's frames, and the documentation images.

MuJoCo renders on the CPU with ``MUJOCO_GL=osmesa`` (``egl`` with a GPU); the renderer is closed
explicitly (:class:`CameraRenderer` is a context manager). Rendering is deterministic: the same
state gives the same pixels.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

# A headless machine has no display: choose CPU rendering unless the caller chose otherwise.
os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

RGB = NDArray[np.uint8]


class CameraRenderer:
    """Renders RGB frames (H, W, 3) of a model's cameras or of a free viewpoint."""

    def __init__(self, model: mujoco.MjModel, width: int, height: int) -> None:
        self._renderer = mujoco.Renderer(model, height, width)

    def __enter__(self) -> CameraRenderer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def render(self, data: mujoco.MjData, camera: int | str | mujoco.MjvCamera) -> RGB:
        """The frame seen by ``camera`` (a model camera id or name, or a free camera)."""
        self._renderer.update_scene(data, camera=camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._renderer.close()


def free_camera(lookat: NDArray[np.float64], distance: float, azimuth_deg: float,
                elevation_deg: float) -> mujoco.MjvCamera:
    """A free (orbit) camera looking at ``lookat`` (W, m) from ``distance`` (m)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = lookat
    cam.distance = distance
    cam.azimuth = azimuth_deg
    cam.elevation = elevation_deg
    return cam


def label(img: RGB, text: str) -> RGB:
    """``img`` with ``text`` written in its top-left corner (white on a dark band)."""
    out = img.copy()
    cv2.rectangle(out, (0, 0), (out.shape[1], 28), (25, 25, 25), thickness=-1)
    cv2.putText(out, text, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1,
                cv2.LINE_AA)
    return out


def contact_sheet(rows: list[tuple[str, RGB, RGB]], scale: float = 0.5) -> RGB:
    """One row per scenario: its name, first and last frame side by side, scaled by ``scale``."""
    tiles = []
    for name, first, last in rows:
        pair = [cv2.resize(label(img, f"{name}: {which}"), None, fx=scale, fy=scale,
                           interpolation=cv2.INTER_AREA)
                for img, which in ((first, "first frame"), (last, "last frame"))]
        tiles.append(np.hstack(pair))
    return np.vstack(tiles)


def write_png(path: Path, rgb: RGB) -> None:
    """Write an RGB image as PNG (deterministic bytes)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[:, :, ::-1])):
        raise OSError(f"cannot write {path}")
