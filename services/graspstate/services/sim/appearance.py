"""Camera-side realism of the simulated scene: print on the object, a textured table, a distractor.

The estimator's models carry flat colours and the AprilTags only; a real lab's images carry more.
:func:`add_appearance` adds, to a scene being built with ``mujoco.MjSpec`` (after the object and
the environment, before ``spec.compile()``):

- **object print** (:attr:`AppearanceConfig.object_print`): a label band (a light background
  with coloured stripes and blocks, lines of text, a barcode) on the object's opaque render parts
  (geoms ``object_<part>``); ``tag_patch`` parts and transparent parts (the water bottle's body)
  are left as they are. The part meshes carry no texture coordinates, and MuJoCo's fallback for
  such meshes is a planar projection (streaks along the sides), so the coordinates are made here:
  a cylindrical map about the part's z_O axis (u = angle, v = height; every object has z_O along
  its long axis), per face corner so that faces across the seam wrap. Faces facing along z_O
  (ends) and faces within a margin of a tag's square map to a plain texel of the part's own
  colour: no print comes near a tag, and the tags are detected as without print.
- **table texture** (:attr:`AppearanceConfig.table_texture`): ``table_mat`` gets a tileable
  wood-grain (planks) or checked-cloth texture around the table's colour, of moderate contrast.
- **distractor** (:attr:`AppearanceConfig.distractor`): one static, collision-free box or
  cylinder with a printed texture, standing on the table where its centre projects 60-80 % of the
  way from the image centre towards an image corner; never in the hand's workspace
  (:data:`WORKSPACE_W`) nor between the camera and it, fully inside the image.

Everything is procedural (numpy and OpenCV drawing from ``rng``; textures are given to MuJoCo as
data, no files) and deterministic: the same ``rng`` state gives the same scene and pixels. The
three parts draw from independent child generators, so switching one off does not change the
others.

Frames: W is the world (z up, the table top at z = 0), O the object's frame (see
:mod:`graspstate.common.models.objects`), T a tag's frame. Lengths in metres.
"""

from __future__ import annotations

import string
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray

from graspstate.common.models.objects import ObjectModel, TagDefinition
from graspstate.services.sim.scene import TABLE_HALF_M, CameraSpec, intrinsics, look_at
from graspstate.services.sim.tags import QUIET_CELLS, TAG36H11_CELLS

F64 = NDArray[np.float64]
U8 = NDArray[np.uint8]

# The hand's and the object's workspace in W (m): (min corner, max corner); nothing is put there.
WORKSPACE_W = ((-0.06, -0.1, 0.0), (0.2, 0.15, 0.3))
WORKSPACE_MARGIN_M = 0.02  # clearance of the distractor's footprint from the workspace
TABLE_EDGE_MARGIN_M = 0.02  # the distractor's footprint stays this far inside the table top
PRINT_TEXEL_M = 0.00025  # object print resolution (m per texel)
PRINT_MAX_PX = 1024
PLAIN_ROWS = 4  # texture rows 0..3 carry the part's plain colour (ends, faces near tags)
END_NORMAL_Z = 0.85  # faces with |n_z| above this (in O) are ends: plain
TAG_DEPTH_M = 0.012  # faces this close to a tag's plane (either side) count as under it
TABLE_TILE_M = 0.5  # the table texture repeats every this (m), seamlessly
TABLE_TEX_PX = 1024
DISTRACTOR_TEX_PX = 512
CORNER_FRACTION = (0.6, 0.8)  # where the distractor's centre projects, centre -> corner
_MAX_TRIES = 400

_LABEL_BACKGROUNDS = ((0.96, 0.95, 0.90), (0.98, 0.98, 0.98), (0.93, 0.88, 0.70),
                      (0.85, 0.92, 0.96), (0.97, 0.90, 0.85))
_INKS = ((0.08, 0.08, 0.10), (0.75, 0.10, 0.10), (0.05, 0.30, 0.65), (0.10, 0.50, 0.20),
         (0.95, 0.70, 0.05), (0.55, 0.15, 0.55), (0.90, 0.45, 0.10))
_DISTRACTOR_COLOURS = ((0.85, 0.75, 0.20), (0.20, 0.45, 0.75), (0.80, 0.30, 0.25),
                       (0.25, 0.60, 0.35), (0.90, 0.90, 0.88), (0.35, 0.30, 0.55))
_TEXT_CHARS = string.ascii_uppercase + string.digits


@dataclass(frozen=True)
class AppearanceConfig:
    """Which additions :func:`add_appearance` makes (all on by default)."""

    object_print: bool = True  # labels / print on the object's visible parts, absent from its model
    table_texture: bool = True  # a textured table top (wood grain or cloth-like pattern)
    distractor: bool = True  # one other object on the table, in the camera's view


def add_appearance(spec: mujoco.MjSpec, obj: ObjectModel, X_WO: np.ndarray, camera: CameraSpec,
                   rng: np.random.Generator, config: AppearanceConfig) -> dict[str, object]:
    """Add print on the object, a table texture and a distractor to ``spec`` (see the module).

    ``spec`` must hold the object (body ``object``, geoms ``object_<part>``) and the environment
    (geom ``table`` with material ``table_mat``) as :func:`graspstate.services.sim.scene.
    build_scene` adds them; ``X_WO`` (4x4, W) is the object's start pose and ``camera`` the scene
    camera. Returns the truth of what was added (JSON-able; only the enabled parts' keys):
    ``{"seeds": [...], "object_print": {...}, "table_texture": {...}, "distractor": {...}}``.
    """
    seeds = [int(s) for s in rng.integers(0, 2**63 - 1, size=3)]
    truth: dict[str, object] = {"seeds": seeds}
    if config.object_print:
        truth["object_print"] = _add_object_print(spec, obj, seeds[0])
    if config.table_texture:
        truth["table_texture"] = _add_table_texture(spec, seeds[1])
    if config.distractor:
        truth["distractor"] = _add_distractor(spec, obj, np.asarray(X_WO, float), camera,
                                              seeds[2])
    return truth


# ---------------------------------------------------------------------------------------------
# Drawing
# ---------------------------------------------------------------------------------------------

def _u8(rgb: tuple[float, ...] | F64) -> NDArray[np.uint8]:
    return np.clip(np.round(np.asarray(rgb[:3], float) * 255.0), 0, 255).astype(np.uint8)


def _pick(rng: np.random.Generator, palette: tuple[tuple[float, float, float], ...],
          avoid: tuple[float, ...] | None = None) -> tuple[float, float, float]:
    """A palette colour, not (close to) ``avoid`` (the farthest one if all are close)."""
    options = [c for c in palette
               if avoid is None or np.linalg.norm(np.subtract(c, avoid[:3])) > 0.25]
    if not options:
        assert avoid is not None
        return max(palette, key=lambda c: float(np.linalg.norm(np.subtract(c, avoid[:3]))))
    return options[int(rng.integers(len(options)))]


def _fill(img: U8, x0: int, x1: int, y0: int, y1: int, rgb: NDArray[np.uint8]) -> None:
    """Fill columns ``x0..x1`` (wrapping round the image width) of rows ``y0..y1``."""
    h, w = img.shape[:2]
    y0, y1 = max(y0, 0), min(y1, h)
    if y1 <= y0 or x1 <= x0:
        return
    img[y0:y1, np.arange(x0, x1) % w] = rgb


def _text(img: U8, rng: np.random.Generator, x: int, y: int, height_px: float,
          rgb: NDArray[np.uint8]) -> None:
    """A line of random words, baseline at row ``y``, letters ``height_px`` tall."""
    words = ["".join(rng.choice(list(_TEXT_CHARS), size=int(rng.integers(2, 9))))
             for _ in range(int(rng.integers(1, 4)))]
    scale = max(height_px, 3.0) / 22.0  # FONT_HERSHEY_SIMPLEX capitals: ~22 px at scale 1
    thickness = max(1, round(height_px / 9.0))
    cv2.putText(img, " ".join(words), (int(x), int(y)), cv2.FONT_HERSHEY_SIMPLEX, scale,
                tuple(int(c) for c in rgb), thickness, cv2.LINE_AA)


def _label(rng: np.random.Generator, width_px: int, height_px: int, px_per_m: float,
           base: tuple[float, ...], band: tuple[float, float],
           rich: bool = True, own_background: bool = False) -> tuple[U8, U8, dict[str, object]]:
    """A print image (H, W, 3), top row first: the base colour, and between the height fractions
    ``band`` (from the top) a label: background, edge stripes and, if ``rich``, colour blocks,
    text and a barcode (else a line of text); the background is the base colour if
    ``own_background``. Also the same without marks (base and background
    only), and the colours used."""
    img = np.empty((height_px, width_px, 3), np.uint8)
    img[:] = _u8(base)
    r0, r1 = round(band[0] * height_px), round(band[1] * height_px)
    band_h = r1 - r0
    bg = tuple(base[:3]) if own_background else _pick(rng, _LABEL_BACKGROUNDS, base)
    ink = _pick(rng, _INKS, bg)
    accent = _pick(rng, _INKS, ink)
    img[r0:r1] = _u8(bg)
    plain = img.copy()

    def mm(v: float) -> int:
        return max(1, round(v * 1e-3 * px_per_m))

    # Edge stripes, full circumference.
    for top in (True, False):
        t = mm(float(rng.uniform(1.0, 3.0)))
        gap = mm(float(rng.uniform(0.0, 2.0)))
        y0 = r0 + gap if top else r1 - gap - t
        _fill(img, 0, width_px, y0, y0 + t, _u8(accent if top else ink))
    if not rich:
        th = mm(float(rng.uniform(1.2, 2.0)))
        if band_h > th + 4:
            _text(img, rng, int(rng.integers(width_px)), r0 + (band_h + th) // 2, th, _u8(ink))
        return img, plain, {"base": [float(c) for c in base[:3]], "background": list(bg),
                            "ink": list(ink), "accent": list(accent)}
    # Colour blocks (a logo field, a band of colour), wrapping round.
    for _ in range(int(rng.integers(2, 5))):
        bw = mm(float(rng.uniform(8.0, 35.0)))
        bh = max(1, round(band_h * float(rng.uniform(0.2, 0.55))))
        x0 = int(rng.integers(width_px))
        y0 = r0 + int(rng.integers(max(1, band_h - bh)))
        _fill(img, x0, x0 + bw, y0, y0 + bh, _u8(_pick(rng, _INKS + _LABEL_BACKGROUNDS, bg)))
    # Lines of text.
    for _ in range(int(rng.integers(3, 8))):
        th = mm(float(rng.uniform(1.5, 4.5)))
        if band_h <= th + 2:
            break
        y = r0 + th + int(rng.integers(max(1, band_h - th)))
        _text(img, rng, int(rng.integers(width_px)), min(y, r1 - 1), th,
              _u8(ink if rng.random() < 0.7 else accent))
    # A barcode: black bars on white.
    bw, bh = mm(float(rng.uniform(14.0, 22.0))), min(mm(float(rng.uniform(7.0, 11.0))), band_h)
    x0 = int(rng.integers(width_px))
    y0 = r0 + int(rng.integers(max(1, band_h - bh + 1)))
    _fill(img, x0, x0 + bw, y0, y0 + bh, _u8((1.0, 1.0, 1.0)))
    x = x0 + mm(1.0)
    while x < x0 + bw - mm(1.0):
        bar = max(1, round(float(rng.choice([0.3, 0.5, 0.8])) * 1e-3 * px_per_m))
        _fill(img, x, x + bar, y0 + 1, y0 + bh - 1, _u8((0.0, 0.0, 0.0)))
        x += bar + max(1, round(float(rng.choice([0.3, 0.5, 0.8])) * 1e-3 * px_per_m))
    colours: dict[str, object] = {"base": [float(c) for c in base[:3]], "background": list(bg),
                                  "ink": list(ink), "accent": list(accent)}
    return img, plain, colours


def _texture(spec: mujoco.MjSpec, name: str, img: U8) -> mujoco.MjsTexture:
    """A 2D RGB texture holding ``img`` (H, W, 3); row 0 is texture coordinate v = 0."""
    tex = spec.add_texture(name=name, type=mujoco.mjtTexture.mjTEXTURE_2D,
                           width=img.shape[1], height=img.shape[0], nchannel=3)
    tex.data = np.ascontiguousarray(img).tobytes()
    return tex


# ---------------------------------------------------------------------------------------------
# Object print
# ---------------------------------------------------------------------------------------------

def _face_texcoords(vertices: F64, faces: NDArray[np.int64],
                    height_px: int) -> tuple[F64, NDArray[np.bool_]]:
    """Texture coordinates (F, 3, 2), one per face corner, of the cylindrical map about the part's
    z_O axis (u = angle / 2 pi; v from z_min at the top of the plain rows to z_max at 1), and
    which faces are ends (facing along z_O: mapped to the plain texel)."""
    centre = 0.5 * (vertices.min(0) + vertices.max(0))
    z0, z1 = float(vertices[:, 2].min()), float(vertices[:, 2].max())
    tri = vertices[faces]  # (F, 3, 3)
    ang = np.arctan2(tri[..., 1] - centre[1], tri[..., 0] - centre[0])
    u = (ang + np.pi) / (2.0 * np.pi)  # [0, 1]
    # A face across the seam: its corners on the low side go round once more (texture repeats).
    wraps = (u.max(1) - u.min(1)) > 0.5
    u = np.where(wraps[:, None] & (u < 0.5), u + 1.0, u)
    rows = PLAIN_ROWS + (height_px - PLAIN_ROWS) * (tri[..., 2] - z0) / max(z1 - z0, 1e-9)
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-15)
    ends = np.abs(n[:, 2]) > END_NORMAL_Z
    return np.stack([u, rows / height_px], axis=-1), ends


def _tag_mask(tri: F64, uv: F64, tags: tuple[TagDefinition, ...], width_px: int,
              height_px: int) -> NDArray[np.bool_]:
    """Texels (H, W) (row 0 at v = 0) whose surface point, as the renderer interpolates it over
    the faces ``tri`` (F, 3, 3) with texture coordinates ``uv`` (F, 3, 2), lies over a tag's
    square and a margin: there the print is left out."""
    mask = np.zeros((height_px, width_px), bool)
    for tag in tags:
        margin = tag.size_m / TAG36H11_CELLS + 0.0015  # one cell more than the quiet zone, 1.5 mm
        X = np.asarray(tag.X_OT)
        c_T = (tri - X[:3, 3]) @ X[:3, :3]  # (F, 3, 3) corners in T
        half = 0.5 * tag.size_m * (TAG36H11_CELLS + 2 * QUIET_CELLS) / TAG36H11_CELLS + margin
        lo, hi = c_T.min(1), c_T.max(1)
        near = ((lo[:, 0] <= half) & (hi[:, 0] >= -half) & (lo[:, 1] <= half)
                & (hi[:, 1] >= -half) & (lo[:, 2] <= TAG_DEPTH_M) & (hi[:, 2] >= -TAG_DEPTH_M))
        for k in np.flatnonzero(near):
            p = uv[k] * [width_px, height_px] - 0.5  # texel coordinates of the corners
            x0, y0 = np.floor(p.min(0)).astype(int)
            x1, y1 = np.ceil(p.max(0)).astype(int)
            xs, ys = np.meshgrid(np.arange(x0, x1 + 1), np.arange(y0, y1 + 1))
            q = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(float)
            T = np.column_stack([p[1] - p[0], p[2] - p[0]])
            if abs(np.linalg.det(T)) < 1e-12:
                continue
            ab = np.linalg.solve(T, (q - p[0]).T).T
            bary = np.column_stack([1.0 - ab.sum(1), ab])
            inside = np.all(bary >= -1e-6, axis=1)
            pts = bary[inside] @ c_T[k]
            over = ((np.abs(pts[:, 0]) <= half) & (np.abs(pts[:, 1]) <= half)
                    & (np.abs(pts[:, 2]) <= TAG_DEPTH_M))
            hit = q[inside][over].astype(int)
            mask[np.clip(hit[:, 1], 0, height_px - 1), hit[:, 0] % width_px] = True
    return mask


def _add_object_print(spec: mujoco.MjSpec, obj: ObjectModel, seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    parts: list[str] = []
    colours: dict[str, object] = {}
    texture_px: dict[str, list[int]] = {}
    tag_texels: dict[str, int] = {}  # texels left plain over the tags
    opaque = [p for p in obj.parts if not p.transparent and p.name != "tag_patch"]
    if not opaque:
        return {"pattern_seed": seed, "parts": parts, "colours": colours}
    heights = [float(np.ptp(p.vertices[:, 2])) for p in opaque]
    main = opaque[int(np.argmax(heights))].name
    for part in opaque:
        v, f = np.asarray(part.vertices, float), np.asarray(part.faces, np.int64)
        centre = 0.5 * (v.min(0) + v.max(0))
        radius = float(np.max(np.hypot(v[:, 0] - centre[0], v[:, 1] - centre[1])))
        height = float(np.ptp(v[:, 2]))
        w_px = int(np.clip(round(2.0 * np.pi * radius / PRINT_TEXEL_M), 64, PRINT_MAX_PX))
        h_px = int(np.clip(round(height / PRINT_TEXEL_M), 32, PRINT_MAX_PX)) + PLAIN_ROWS
        px_per_m = w_px / (2.0 * np.pi * radius)
        if part.name == "label":
            band = (0.0, 1.0)  # the part is a label: printed all over
        elif part.name == main:
            lo = float(rng.uniform(0.22, 0.32))
            band = (lo, lo + float(rng.uniform(0.40, 0.55)))
        else:
            lo = float(rng.uniform(0.3, 0.5))
            band = (lo, lo + float(rng.uniform(0.2, 0.35)))
        img, plain, used = _label(rng, w_px, h_px - PLAIN_ROWS, px_per_m, tuple(part.rgba),
                                  band, rich=part.name in (main, "label"),
                                  own_background=part.name == "label")
        uv, ends = _face_texcoords(v, f, h_px)
        mask = _tag_mask(v[f], uv, obj.tags, w_px, h_px)
        uv[ends] = [0.5 / w_px, 1.5 / h_px]  # a texel of the plain rows
        # Top row first -> row 0 at z_min (v = 0), above the plain rows; no print over the tags.
        head = np.broadcast_to(_u8(part.rgba), (PLAIN_ROWS, w_px, 3))
        tex_img = np.concatenate([head, img[::-1]], axis=0)
        tex_img = np.where(mask[..., None], np.concatenate([head, plain[::-1]], axis=0), tex_img)
        name = f"object_{part.name}"
        tex = _texture(spec, f"{name}_print", tex_img)
        mat = spec.add_material(name=f"{name}_print_mat", rgba=[1.0, 1.0, 1.0, 1.0],
                                specular=0.3, shininess=0.3)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
        mesh = spec.mesh(name)
        mesh.usertexcoord = uv.reshape(-1).tolist()
        mesh.userfacetexcoord = np.arange(3 * len(f), dtype=np.int64).tolist()
        geom = spec.geom(name)
        geom.material = mat.name
        geom.rgba = [1.0, 1.0, 1.0, float(part.rgba[3])]  # the texture carries the colour
        parts.append(part.name)
        colours[part.name] = {**used, "band_from_top": [float(band[0]), float(band[1])]}
        texture_px[part.name] = [w_px, h_px]
        tag_texels[part.name] = int(mask.sum())
    return {"pattern_seed": seed, "parts": parts, "colours": colours, "texture_px": texture_px,
            "tag_texels": tag_texels,
            "untouched": [p.name for p in obj.parts if p.name not in parts]}


# ---------------------------------------------------------------------------------------------
# Table texture
# ---------------------------------------------------------------------------------------------

def _periodic_noise(rng: np.random.Generator, n: int, scale_px: tuple[float, float]) -> F64:
    """Tileable smooth noise (n, n), zero mean, unit std: white noise low-passed by a Gaussian of
    ``scale_px`` (rows, columns) in the Fourier domain."""
    white = rng.standard_normal((n, n))
    fy = np.fft.fftfreq(n)[:, None]
    fx = np.fft.fftfreq(n)[None, :]
    g = np.exp(-2.0 * np.pi**2 * ((fy * scale_px[0]) ** 2 + (fx * scale_px[1]) ** 2))
    out = np.real(np.fft.ifft2(np.fft.fft2(white) * g))
    return (out - out.mean()) / max(float(out.std()), 1e-12)


def _wood(rng: np.random.Generator, n: int, base: F64) -> tuple[F64, dict[str, object]]:
    """Planks along the texture's columns (u), with grain, knots-like warps and dark seams."""
    px_per_m = n / TABLE_TILE_M
    planks = int(rng.integers(3, 6))  # per tile: the texture stays tileable
    rows = np.arange(n)[:, None] / n
    plank = np.minimum((rows * planks).astype(int), planks - 1)
    phase = rng.uniform(0.0, 1.0, size=planks)[plank]
    warp = _periodic_noise(rng, n, (0.02 * px_per_m, 0.15 * px_per_m))
    rings = int(rng.integers(40, 80))  # grain lines per tile across the planks
    grain = np.sin(2.0 * np.pi * (rings * rows + phase + 0.35 * warp))
    streaks = _periodic_noise(rng, n, (0.0008 * px_per_m, 0.03 * px_per_m))
    tone = rng.uniform(-0.06, 0.06, size=planks)[plank]
    shade = 1.0 + tone + 0.05 * grain + 0.04 * streaks
    seam = (rows * planks * n) % n < max(1.0, 0.0015 * px_per_m * planks)
    shade = np.where(np.broadcast_to(seam, shade.shape), 0.6, shade)
    rgb = base[None, None, :] * shade[..., None]
    rgb *= np.array([1.0, 0.97, 0.93]) ** grain[..., None]  # darker lines a little redder
    return rgb, {"planks_per_tile": planks, "grain_lines_per_tile": rings}


def _cloth(rng: np.random.Generator, n: int, base: F64) -> tuple[F64, dict[str, object]]:
    """A checked cloth: two crossing stripe sets of a second colour, a fine weave, mottling."""
    checks = int(rng.integers(10, 20))  # per tile
    other = base * rng.uniform(0.75, 0.88) + np.array(rng.uniform(-0.04, 0.04, size=3))
    rows = (np.arange(n)[:, None] * checks // n) % 2
    cols = (np.arange(n)[None, :] * checks // n) % 2
    mix = 0.5 * (rows + cols)  # 0, 0.5, 1: the plain, crossed and doubled squares
    rgb = base[None, None, :] * (1.0 - mix[..., None]) + other[None, None, :] * mix[..., None]
    weave_period = 4  # px: threads of about 2 mm
    ii, jj = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    weave = np.where(((ii // weave_period) + (jj // weave_period)) % 2 == 0, 1.03, 0.97)
    mottle = 1.0 + 0.04 * _periodic_noise(rng, n, (20.0, 20.0))
    return rgb * (weave * mottle)[..., None], {"checks_per_tile": checks,
                                               "second_colour": [float(c) for c in other]}


def _add_table_texture(spec: mujoco.MjSpec, seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    mat = spec.material("table_mat")
    base = np.asarray(mat.rgba[:3], float) * rng.uniform(0.9, 1.1, size=3)
    kind = "wood" if rng.random() < 0.6 else "cloth"
    rgb, extra = (_wood if kind == "wood" else _cloth)(rng, TABLE_TEX_PX, base)
    img = np.clip(np.round(rgb * 255.0), 0, 255).astype(np.uint8)
    tex = _texture(spec, "table_tex", img)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    mat.rgba = [1.0, 1.0, 1.0, 1.0]
    mat.texuniform = True  # texrepeat counts repeats per metre
    mat.texrepeat = [1.0 / TABLE_TILE_M, 1.0 / TABLE_TILE_M]
    grey = img.astype(float).mean(axis=2)
    return {"kind": kind, "base_rgb": [float(c) for c in base], "tile_m": TABLE_TILE_M,
            "texture_px": [TABLE_TEX_PX, TABLE_TEX_PX], "grey_mean": float(grey.mean()),
            "grey_std": float(grey.std()), **extra}


# ---------------------------------------------------------------------------------------------
# Distractor
# ---------------------------------------------------------------------------------------------

def _camera_frame(camera: CameraSpec) -> tuple[F64, F64, F64]:
    """Camera position (3,) in W, ``R_WC`` (OpenCV axes: z forward, x right, y down), ``K``."""
    pos = np.asarray(camera.pos_W, float)
    R = look_at(pos, np.asarray(camera.target_W, float)) @ np.diag([1.0, -1.0, -1.0])
    return pos, R, intrinsics(camera.width, camera.height, camera.fovy_deg)


def _project(points_W: F64, pos: F64, R: F64, K: F64) -> tuple[F64, F64]:
    """Pixel coordinates (N, 2) and depths (N,) of points (N, 3) in W."""
    p_C = (points_W - pos) @ R
    uv = p_C @ K.T
    return uv[:, :2] / uv[:, 2:3], p_C[:, 2]


def _ray_hits_box_behind(origin: F64, points: F64, lo: F64, hi: F64) -> bool:
    """Whether a ray from ``origin`` through any of ``points`` (N, 3) meets the box [lo, hi]
    beyond that point (the point would hide part of the box from ``origin``)."""
    d = points - origin  # (N, 3), the point at ray parameter 1
    with np.errstate(divide="ignore", invalid="ignore"):
        t_a = (lo - origin) / d
        t_b = (hi - origin) / d
    t_a = np.where(d == 0.0, np.where((origin >= lo) & (origin <= hi), -np.inf, np.inf), t_a)
    t_b = np.where(d == 0.0, np.where((origin >= lo) & (origin <= hi), np.inf, -np.inf), t_b)
    t_near = np.minimum(t_a, t_b).max(axis=1)
    t_far = np.maximum(t_a, t_b).min(axis=1)
    return bool(np.any((t_near <= t_far) & (t_far > 1.0) & (t_far > 0.0)))


def _box_points(half: F64, X: F64) -> F64:
    """A grid of points (N, 3) in W over the surface of the box of half extents ``half`` at
    pose ``X``."""
    g = np.linspace(-1.0, 1.0, 5)
    grid_a, grid_b = np.meshgrid(g, g, indexing="ij")
    a, b = grid_a.ravel(), grid_b.ravel()
    pts = []
    for axis in range(3):
        for s in (-1.0, 1.0):
            p = np.zeros((a.size, 3))
            p[:, axis] = s
            p[:, (axis + 1) % 3] = a
            p[:, (axis + 2) % 3] = b
            pts.append(p)
    local = np.concatenate(pts) * half
    return local @ X[:3, :3].T + X[:3, 3]


def _add_distractor(spec: mujoco.MjSpec, obj: ObjectModel, X_WO: F64, camera: CameraSpec,
                    seed: int) -> dict[str, object]:
    rng = np.random.default_rng(seed)
    pos, R, K = _camera_frame(camera)
    centre_px = np.array([0.5 * camera.width - 0.5, 0.5 * camera.height - 0.5])
    corners_px = np.array([[-0.5, -0.5], [camera.width - 0.5, -0.5],
                           [-0.5, camera.height - 0.5], [camera.width - 0.5, camera.height - 0.5]])
    ws_lo = np.asarray(WORKSPACE_W[0], float)
    ws_hi = np.asarray(WORKSPACE_W[1], float)
    # The object at its start pose must stay in the workspace (it is then never hidden either).
    obj_W = np.asarray(obj.mesh_vertices) @ X_WO[:3, :3].T + X_WO[:3, 3]
    hx, hy = TABLE_HALF_M[0] - TABLE_EDGE_MARGIN_M, TABLE_HALF_M[1] - TABLE_EDGE_MARGIN_M
    for _ in range(_MAX_TRIES):
        shape = "box" if rng.random() < 0.5 else "cylinder"
        if shape == "box":
            half = np.array([rng.uniform(0.02, 0.04), rng.uniform(0.015, 0.03),
                             rng.uniform(0.025, 0.05)])
        else:
            r = float(rng.uniform(0.02, 0.035))
            half = np.array([r, r, rng.uniform(0.03, 0.055)])
        yaw = float(rng.uniform(0.0, np.pi)) if shape == "box" else 0.0
        corner = int(rng.integers(4))
        frac = float(rng.uniform(*CORNER_FRACTION))
        along = corners_px[corner] - centre_px
        side = np.array([-along[1], along[0]]) / np.linalg.norm(along)
        jitter = float(rng.uniform(-0.04, 0.04)) * float(np.linalg.norm(along))
        q = centre_px + frac * along + jitter * side
        ray = R @ np.linalg.solve(K, np.array([q[0], q[1], 1.0]))
        if ray[2] >= -1e-9:
            continue  # above the horizon: no table there
        c = pos + ray * ((half[2] - pos[2]) / ray[2])  # the centre at half height projects at q
        if not (-hx < c[0] < hx and -hy < c[1] < hy):
            continue
        Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0.0], [np.sin(yaw), np.cos(yaw), 0.0],
                       [0.0, 0.0, 1.0]])
        X = np.eye(4)
        X[:3, :3], X[:3, 3] = Rz, c
        pts = _box_points(half, X)  # the cylinder's bounding box: conservative
        foot_lo, foot_hi = pts.min(0), pts.max(0)
        if not (-hx < foot_lo[0] and foot_hi[0] < hx and -hy < foot_lo[1] and foot_hi[1] < hy):
            continue
        if np.all(foot_hi[:2] > ws_lo[:2] - WORKSPACE_MARGIN_M) and \
                np.all(foot_lo[:2] < ws_hi[:2] + WORKSPACE_MARGIN_M):
            continue  # in (or too close to) the workspace
        uv, depth = _project(pts, pos, R, K)
        if np.any(depth <= 0.05) or np.any(uv < 2.0) or np.any(uv[:, 0] > camera.width - 3.0) \
                or np.any(uv[:, 1] > camera.height - 3.0):
            continue  # not fully in the image
        if _ray_hits_box_behind(pos, pts, ws_lo, ws_hi) or \
                _ray_hits_box_behind(pos, pts, obj_W.min(0), obj_W.max(0)):
            continue  # it would hide part of the workspace or the object
        break
    else:
        raise ValueError(f"no place for a distractor in the view of camera {camera}")
    colour = _pick(rng, _DISTRACTOR_COLOURS)
    n = DISTRACTOR_TEX_PX
    px_per_m = n / max(2.0 * half[2], 2.0 * np.pi * half[0] if shape == "cylinder" else 0.0)
    img, _, used = _label(rng, n, n, px_per_m, colour, (0.15, 0.85))
    tex = _texture(spec, "distractor_tex", img[::-1])
    mat = spec.add_material(name="distractor_mat", rgba=[1.0, 1.0, 1.0, 1.0], specular=0.2,
                            shininess=0.2)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    quat = [float(np.cos(0.5 * yaw)), 0.0, 0.0, float(np.sin(0.5 * yaw))]
    if shape == "box":
        gtype, size, size_m = mujoco.mjtGeom.mjGEOM_BOX, half.tolist(), (2.0 * half).tolist()
    else:
        gtype, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [float(half[0]), float(half[2]), 0.0]
        size_m = [float(half[0]), float(2.0 * half[2])]
    spec.worldbody.add_geom(name="distractor", type=gtype, size=size, pos=c.tolist(), quat=quat,
                            material=mat.name, contype=0, conaffinity=0, group=0)
    centre_uv, _ = _project(c[None, :], pos, R, K)
    return {"shape": shape,
            "size_m": [float(s) for s in size_m],  # box: edges (x, y, z); cylinder: radius, height
            "X_W": [[float(x) for x in row] for row in X],
            "rgba": [float(colour[0]), float(colour[1]), float(colour[2]), 1.0],
            "image_px": [float(x) for x in centre_uv[0]], "corner": corner,
            "corner_fraction": frac, "print_colours": used}
