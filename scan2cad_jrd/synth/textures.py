"""Textured render mode: solid 3D noise textures, Lambert shading, synthetic photo sets.

Every surface point gets a colour from a *solid* texture, a function of its world position and the
material of its mesh, so the same point has the same colour in every view (what SfM needs to match
features). The albedo mixes two per-material colours by a sharp-edged low-frequency noise pattern
(blotches give corners and blobs for SIFT) and modulates it with fine-grained high-frequency noise;
shading is Lambertian from one directional light plus ambient.

The value noise is written by hand with numpy: no library in our stack (numpy, scipy, Open3D,
trimesh, OpenCV) provides solid 3D noise evaluated at arbitrary ray-hit points.
"""
from __future__ import annotations

import io as _io
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import List, NamedTuple, Optional, Sequence, Tuple

import numpy as np
from PIL import Image

from scan2cad_jrd.errors import PathLike
from scan2cad_jrd.io.atomic import write_bytes_atomic, write_json_atomic
from scan2cad_jrd.structures._checks import as_array
from scan2cad_jrd.synth.cameras import PinholeIntrinsics, camera_rays
from scan2cad_jrd.synth.scanner import LabelledMesh, RaycastTarget

log = logging.getLogger(__name__)

_M1, _M2 = np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB)
# Odd 64-bit multipliers that spread the lattice coordinates before the finaliser.
_P = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
               0xFF51AFD7ED558CCD], np.uint64)
_CORNERS = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.int64)  # (8, 3)
_CHUNK = 32768


def _finalise(h: np.ndarray) -> np.ndarray:
    """splitmix64 finaliser of uint64 keys -> floats in [0, 1)."""
    with np.errstate(over="ignore"):
        h = (h ^ (h >> np.uint64(30))) * _M1
        h = (h ^ (h >> np.uint64(27))) * _M2
        h = h ^ (h >> np.uint64(31))
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


def _key(*keys) -> np.ndarray:
    """Linear mix of up to five integer arrays into uint64 keys (wrapping arithmetic)."""
    with np.errstate(over="ignore"):
        h = np.uint64(0x2545F4914F6CDD1D)
        for k, p in zip(keys, _P):
            h = h + np.asarray(k).astype(np.int64).astype(np.uint64) * p
    return h


def hash01(*keys: np.ndarray) -> np.ndarray:
    """Deterministic hash of up to five integer arrays (broadcast together) to floats in [0, 1).

    A linear mix of the keys followed by the splitmix64 finaliser; equal keys give equal values on
    every machine.
    """
    if not 1 <= len(keys) <= len(_P):
        raise ValueError(f"hash01 takes 1 to {len(_P)} key arrays, got {len(keys)}")
    return _finalise(_key(*keys))


def value_noise(points: np.ndarray, frequency: float, seed: int = 0, channel: np.ndarray = 0) -> np.ndarray:
    """Solid 3D value noise in [0, 1].

    points : (N, 3) float64; frequency : lattice cells per metre; channel : (N,) or scalar int that
    selects an independent noise field (e.g. the material). Lattice values are hashed and blended
    with a quintic fade, so the field is C2-smooth with features of size ``1 / frequency``.
    """
    pts = np.asarray(points, np.float64)
    if len(pts) > _CHUNK:  # blocks keep the (n, 8) uint64 temporaries in cache: ~2x faster
        ch = np.broadcast_to(np.asarray(channel, np.int64), (len(pts),))
        return np.concatenate([value_noise(pts[i:i + _CHUNK], frequency, seed, ch[i:i + _CHUNK])
                               for i in range(0, len(pts), _CHUNK)])
    p = pts * frequency
    cell = np.floor(p)
    f = p - cell
    fade = f * f * f * (f * (f * 6.0 - 15.0) + 10.0)
    ch = np.broadcast_to(np.asarray(channel, np.int64), (len(p),))
    ci = cell.astype(np.int64)
    base = _key(ci[:, 0], ci[:, 1], ci[:, 2], ch, np.int64(seed))  # (N,) key of the lower corner
    # The key is linear in the lattice coordinates, so a corner's key is the base key plus a constant.
    with np.errstate(over="ignore"):
        offsets = (_CORNERS.astype(np.uint64) * _P[:3]).sum(axis=1, dtype=np.uint64)  # (8,)
        vals = _finalise(base[:, None] + offsets[None, :])  # (N, 8)
    wx, wy, wz = (np.stack([1.0 - fade[:, a], fade[:, a]], 1) for a in range(3))  # (N, 2) each
    w = (wx[:, :, None, None] * wy[:, None, :, None] * wz[:, None, None, :]).reshape(len(p), 8)  # _CORNERS order
    return np.einsum("nk,nk->n", vals, w)


def fractal_noise(points: np.ndarray, base_frequency: float, octaves: int, seed: int = 0, channel=0,
                  lacunarity: float = 2.13, gain: float = 0.5) -> np.ndarray:
    """Sum of ``octaves`` value-noise layers (fBm), normalised to [0, 1]. points: (N, 3) float64."""
    total = np.zeros(len(points))
    amp, norm, freq = 1.0, 0.0, base_frequency
    for o in range(octaves):  # a few octaves, each one vectorised over all points
        total += amp * value_noise(points, freq, seed + 7919 * o, channel)
        norm += amp
        amp *= gain
        freq *= lacunarity
    return total / norm


def _hsv_to_rgb(h: np.ndarray, s: np.ndarray, v: np.ndarray) -> np.ndarray:
    i = np.floor(h * 6.0).astype(np.int64) % 6
    f = h * 6.0 - np.floor(h * 6.0)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    table = np.stack([np.stack(c, -1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))])
    return table[i, np.arange(len(h))]


@dataclass(frozen=True)
class TextureConfig:
    """Solid texture and shading.

    blotch_frequency : cells/m of the two-colour pattern; blotch_sharpness : width of its edge in
    noise units (smaller: sharper); detail_frequency, detail_octaves, detail_contrast : fine grain;
    light_direction : direction *towards* the light (world, normalised on use); ambient : share of
    light that reaches surfaces facing away; background : RGB in [0, 1] where nothing is hit;
    supersample : rays per pixel along each axis (anti-aliasing of the photos);
    pixel_noise : std of the Gaussian image noise in 8-bit units.
    """

    blotch_frequency: float = 3.0
    blotch_sharpness: float = 0.06
    detail_frequency: float = 18.0
    detail_octaves: int = 3
    detail_contrast: float = 0.45
    light_direction: Tuple[float, float, float] = (0.35, -0.55, 0.75)
    ambient: float = 0.35
    background: Tuple[float, float, float] = (0.82, 0.86, 0.9)
    supersample: int = 1
    pixel_noise: float = 1.0

    def __post_init__(self) -> None:
        if self.supersample < 1:
            raise ValueError(f"TextureConfig.supersample must be >= 1, got {self.supersample}")
        if not 0 <= self.ambient <= 1:
            raise ValueError(f"TextureConfig.ambient must be in [0, 1], got {self.ambient}")
        if self.detail_octaves < 1:
            raise ValueError(f"TextureConfig.detail_octaves must be >= 1, got {self.detail_octaves}")
        if np.linalg.norm(self.light_direction) == 0:
            raise ValueError("TextureConfig.light_direction must not be zero")


def material_colors(material: np.ndarray, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    """Two base colours per material: ``(c1 (N, 3), c2 (N, 3))`` float64 in [0, 1].

    c1 is a random mid-saturation hue; c2 a shifted hue, darker or lighter, so the pattern always has
    contrast.
    """
    mats, inverse = np.unique(np.asarray(material, np.int64), return_inverse=True)
    c1, c2 = _palette(mats, seed)
    return c1[inverse.ravel()], c2[inverse.ravel()]


def _palette(m: np.ndarray, seed: int) -> Tuple[np.ndarray, np.ndarray]:
    hue = hash01(m, seed, 1)
    c1 = _hsv_to_rgb(hue, 0.35 + 0.45 * hash01(m, seed, 2), 0.55 + 0.4 * hash01(m, seed, 3))
    shift = 0.15 + 0.35 * hash01(m, seed, 4)
    dark = hash01(m, seed, 5) < 0.5
    v2 = np.where(dark, 0.2 + 0.2 * hash01(m, seed, 6), 0.85 + 0.15 * hash01(m, seed, 6))
    c2 = _hsv_to_rgb((hue + shift) % 1.0, 0.25 + 0.6 * hash01(m, seed, 7), v2)
    return c1, c2


@dataclass(frozen=True)
class SolidTextureShader:
    """A :class:`~scan2cad_jrd.synth.scanner.Shader`: solid-textured, Lambert-shaded colours.

    seed : texture seed (the same seed gives the same colours in every view and run).
    """

    seed: int = 0
    config: TextureConfig = TextureConfig()

    def albedo(self, points: np.ndarray, material: np.ndarray) -> np.ndarray:
        """(N, 3) float64 albedo in [0, 1]. points: (N, 3) float64 world; material: (N,) int64."""
        cfg = self.config
        pts = as_array("points", points, np.float64, (None, 3))
        mat = np.asarray(material, np.int64)
        c1, c2 = material_colors(mat, self.seed)
        blotch = fractal_noise(pts, cfg.blotch_frequency, 3, self.seed + 101, mat)
        t = np.clip((blotch - 0.5) / cfg.blotch_sharpness + 0.5, 0.0, 1.0)
        t = t * t * (3 - 2 * t)
        base = c1 + (c2 - c1) * t[:, None]
        detail = fractal_noise(pts, cfg.detail_frequency, cfg.detail_octaves, self.seed + 202, mat)
        return np.clip(base * (1.0 + 2.0 * cfg.detail_contrast * (detail[:, None] - 0.5)), 0.0, 1.0)

    def __call__(self, points: np.ndarray, normals: np.ndarray, ray_dirs: np.ndarray,
                 material: np.ndarray) -> np.ndarray:
        cfg = self.config
        n = np.asarray(normals, np.float64)
        d = np.asarray(ray_dirs, np.float64)
        n = np.where((np.einsum("ij,ij->i", n, d) > 0)[:, None], -n, n)  # face the camera
        light = np.asarray(cfg.light_direction, np.float64)
        light = light / np.linalg.norm(light)
        lambert = cfg.ambient + (1.0 - cfg.ambient) * np.clip(n @ light, 0.0, 1.0)
        return (self.albedo(points, material) * lambert[:, None]).astype(np.float32)


def _meshes_of(scene) -> List[LabelledMesh]:
    if isinstance(scene, (list, tuple)):
        return list(scene)
    return scene.labelled_meshes()


def render_photos(
    scene,
    cameras: Sequence[np.ndarray],
    intrinsics: PinholeIntrinsics,
    seed: int = 0,
    config: TextureConfig = TextureConfig(),
) -> List[np.ndarray]:
    """Render textured photos of a scene.

    scene : a :class:`~scan2cad_jrd.synth.scenes.Scene` or a list of :class:`LabelledMesh`;
    cameras : (4, 4) ``world_from_camera`` poses; intrinsics : the exact pinhole camera of every
    image (pixel convention of :mod:`scan2cad_jrd.synth.cameras`). seed : the texture seed (a scan
    shaded with ``SolidTextureShader(seed, config)`` has the photos' colours) and the image noise.
    Returns one (H, W, 3) uint8 RGB image per camera.
    """
    rng = np.random.default_rng([int(seed), 0x50484F54])  # image noise stream, apart from the texture
    shader = SolidTextureShader(int(seed), config)
    target = RaycastTarget(_meshes_of(scene), cull_back_faces=True)
    k = config.supersample
    hi = intrinsics.scaled(k)
    bg = np.asarray(config.background, np.float64)
    images = []
    for i, pose in enumerate(cameras):
        pose = as_array(f"cameras[{i}]", pose, np.float64, (4, 4))
        rays = camera_rays(hi, pose)
        hits = target.cast(rays)
        d = rays[:, 3:].astype(np.float64)
        colour = np.tile(bg, (len(rays), 1))
        idx = np.flatnonzero(hits.hit)
        if idx.size:
            pts = pose[:3, 3] + hits.t[idx, None] * d[idx]
            dirs = d[idx] / np.linalg.norm(d[idx], axis=1, keepdims=True)
            colour[idx] = shader(pts, hits.normal[idx], dirs, hits.material[idx])
        img = colour.reshape(intrinsics.height, k, intrinsics.width, k, 3).mean(axis=(1, 3)) * 255.0
        if config.pixel_noise > 0:
            img = img + rng.normal(0.0, config.pixel_noise, img.shape)
        images.append(np.clip(np.round(img), 0, 255).astype(np.uint8))
    return images


class PhotoSet(NamedTuple):
    """Files of a written photo set: images (in camera order), cameras.json, gt.json (or None)."""

    images: List[Path]
    cameras: Path
    ground_truth: Optional[Path]


def encode_image(image: np.ndarray, fmt: str = "jpg", quality: int = 95) -> bytes:
    """Encode an (H, W, 3) uint8 RGB image as JPG or PNG bytes."""
    arr = as_array("image", image, np.uint8, (None, None, 3))
    buf = _io.BytesIO()
    f = fmt.lower()
    if f in ("jpg", "jpeg"):
        Image.fromarray(arr).save(buf, format="JPEG", quality=int(quality), subsampling=0)
    elif f == "png":
        Image.fromarray(arr).save(buf, format="PNG")
    else:
        raise ValueError(f"image format must be 'jpg' or 'png', got {fmt!r}")
    return buf.getvalue()


def write_photo_set(
    folder: PathLike,
    scene,
    cameras: Sequence[np.ndarray],
    intrinsics: PinholeIntrinsics,
    seed: int = 0,
    config: TextureConfig = TextureConfig(),
    image_format: str = "jpg",
    quality: int = 95,
    ground_truth: Optional[dict] = None,
) -> PhotoSet:
    """Render and write a synthetic photo set.

    Writes ``folder/images/NNN.<fmt>``, ``folder/cameras.json`` (pixel convention, per image: file,
    K (3, 3), world_from_camera (4, 4)) and ``folder/gt.json`` (``ground_truth``, or the scene's own
    ``ground_truth()`` when the scene has one, plus the seed and camera poses). All writes are atomic.
    """
    folder = Path(folder)
    ext = "jpg" if image_format.lower() in ("jpg", "jpeg") else image_format.lower()
    if ext not in ("jpg", "png"):
        raise ValueError(f"image format must be 'jpg' or 'png', got {image_format!r}")
    images = render_photos(scene, cameras, intrinsics, seed, config)
    files = []
    for i, img in enumerate(images):
        files.append(write_bytes_atomic(folder / "images" / f"{i:03d}.{ext}", encode_image(img, ext, quality)))
    K = intrinsics.matrix.tolist()
    cams = {
        "pixel_convention": "top-left image corner at (0, 0); pixel (i, j) centre at (i + 0.5, j + 0.5) (COLMAP)",
        "camera_frame": "x right, y down, z forward",
        "intrinsics": intrinsics.to_json(),
        "images": [{"file": f"images/{p.name}", "K": K, "world_from_camera": np.asarray(c, float).tolist()}
                   for p, c in zip(files, cameras)],
    }
    cam_path = write_json_atomic(folder / "cameras.json", cams)
    gt = ground_truth
    if gt is None and hasattr(scene, "ground_truth"):
        gt = scene.ground_truth()
    gt_path = None
    if gt is not None:
        gt = dict(gt, seed=int(seed), world_from_camera=[np.asarray(c, float).tolist() for c in cameras],
                  intrinsics=intrinsics.to_json())
        gt_path = write_json_atomic(folder / "gt.json", gt)
    log.info("wrote %d photos to %s", len(files), folder)
    return PhotoSet(files, cam_path, gt_path)


__all__ = [
    "hash01", "value_noise", "fractal_noise", "TextureConfig", "material_colors", "SolidTextureShader",
    "render_photos", "PhotoSet", "encode_image", "write_photo_set",
]
