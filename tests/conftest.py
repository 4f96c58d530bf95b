"""Suite-wide settings: CPU rendering for MuJoCo (no GPU on CI), repo paths."""

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")

REPO = Path(__file__).resolve().parents[1]
