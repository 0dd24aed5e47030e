"""CPU densification of an SfM reconstruction by two-view stereo (COLMAP's PatchMatch needs CUDA).

For neighbouring registered images (many shared sparse points, a useful triangulation angle, a
sideways baseline and similar viewing directions) each pair is undistorted and rectified with
OpenCV (``cv2.stereoRectify`` + ``initUndistortRectifyMap`` from the recovered relative pose),
matched with ``cv2.StereoSGBM``, filtered by a left-right consistency check and by the depth range
of the pair's sparse points, reprojected to 3D (``cv2.reprojectImageTo3D``) and taken to the world
frame. The pair clouds are fused with Open3D (voxel downsample, statistical outlier removal).

Camera conventions: poses are ``cam_from_world`` (x right, y down, z forward); ``K`` is in COLMAP's
pixel convention (the image's top-left corner at (0, 0)) and is converted to OpenCV's here.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from scan2cad_jrd import deps
from scan2cad_jrd.errors import InputError
from scan2cad_jrd.geometry.transforms import apply_transform
from scan2cad_jrd.photos.intrinsics import opencv_from_colmap_K, scale_K
from scan2cad_jrd.structures import PointCloud

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DenseConfig:
    """Settings of the CPU densifier.

    max_image_size : long side the images are resized to before stereo (pixels).
    partners_per_image : stereo partners chosen for each image (best first).
    max_pairs : at most this many pairs in all.
    min_shared_points : sparse points two images must share to be paired.
    min_triangulation_deg, max_triangulation_deg : range of the pair's median triangulation angle.
    target_triangulation_deg : the angle a pair's score prefers.
    max_view_angle_deg : largest angle between the two optical axes.
    min_sideways : smallest sine of the angle between the baseline and the optical axis
        (forward motion rectifies badly).
    block_size, uniqueness_ratio, speckle_window, speckle_range : StereoSGBM settings.
    max_disparities : pairs that would need a wider disparity search are skipped.
    min_texture : smallest grey-level standard deviation (0-255) in the block around a pixel
        (untextured areas such as the sky give unreliable matches).
    lr_max_diff : left-right consistency tolerance (pixels).
    depth_margin : relative slack on the sparse points' depth range.
    rectify_alpha : ``cv2.stereoRectify`` free scaling (0 = only valid pixels, 1 = all pixels,
        -1 = OpenCV's automatic choice, which keeps the most matches on converging views).
    voxel_fraction : fusion voxel size as a fraction of the sparse cloud's robust diagonal
        (SfM units are arbitrary).
    outlier_neighbors, outlier_std_ratio : Open3D statistical outlier removal.
    """

    max_image_size: int = 640
    partners_per_image: int = 1
    max_pairs: int = 30
    min_shared_points: int = 15
    min_triangulation_deg: float = 3.0
    max_triangulation_deg: float = 40.0
    target_triangulation_deg: float = 12.0
    max_view_angle_deg: float = 45.0
    min_sideways: float = 0.6
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    max_disparities: int = 384
    min_texture: float = 3.0
    lr_max_diff: float = 1.0
    depth_margin: float = 0.3
    rectify_alpha: float = -1.0
    voxel_fraction: float = 0.003
    outlier_neighbors: int = 20
    outlier_std_ratio: float = 2.0

    def __post_init__(self) -> None:
        if self.max_image_size < 64:
            raise InputError(f"dense max_image_size must be >= 64, got {self.max_image_size}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise InputError(f"block_size must be a positive odd number, got {self.block_size}")
        if not 0 < self.min_triangulation_deg < self.max_triangulation_deg:
            raise InputError("need 0 < min_triangulation_deg < max_triangulation_deg")
        if self.partners_per_image < 1 or self.max_pairs < 1:
            raise InputError("partners_per_image and max_pairs must be >= 1")
        if self.min_texture < 0 or self.max_disparities < 16:
            raise InputError("min_texture must be >= 0 and max_disparities >= 16")
        if self.voxel_fraction < 0 or self.outlier_neighbors < 1 or self.outlier_std_ratio <= 0:
            raise InputError("voxel_fraction must be >= 0, outlier_neighbors >= 1, outlier_std_ratio > 0")


@dataclass
class StereoView:
    """One image ready for stereo.

    image : (H, W, 3) uint8 BGR pixels (already resized; ``K`` matches this size).
    K : (3, 3) float64 intrinsics in COLMAP's pixel convention.
    dist : (k,) float64 OpenCV distortion coefficients (k in 4, 5, 8), zeros for none.
    cam_from_world : (4, 4) float64.
    name : for logging.
    """

    image: np.ndarray
    K: np.ndarray
    dist: np.ndarray
    cam_from_world: np.ndarray
    name: str = ""


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _centres_axes(cam_from_world: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    r, t = cam_from_world[:, :3, :3], cam_from_world[:, :3, 3]
    centres = -np.einsum("nji,nj->ni", r, t)
    axes = r[:, 2, :]  # optical axis (camera z) in world
    return centres, axes


def select_pairs(cam_from_world, points, visibility, config: DenseConfig = DenseConfig()) -> List[Tuple[int, int, float]]:
    """Choose stereo pairs among N registered views.

    cam_from_world : (N, 4, 4) float64; points : (M, 3) float64 sparse points;
    visibility : (M, N) bool, point m is observed in view n.
    Returns ``[(i, j, score), ...]`` with ``i < j``, best first, at most ``max_pairs``.
    """
    cfw = np.asarray(cam_from_world, np.float64)
    pts = np.asarray(points, np.float64)
    vis = np.asarray(visibility, bool)
    n = len(cfw)
    if cfw.shape != (n, 4, 4) or pts.ndim != 2 or pts.shape[1] != 3 or vis.shape != (len(pts), n):
        raise ValueError(
            f"need cam_from_world (N, 4, 4), points (M, 3), visibility (M, N); got {cfw.shape}, {pts.shape}, {vis.shape}"
        )
    if n < 2 or len(pts) == 0:
        return []
    centres, axes = _centres_axes(cfw)
    shared = vis.T.astype(np.int64) @ vis.astype(np.int64)  # (N, N) co-visibility counts
    cos_view = axes @ axes.T
    scores = np.full((n, n), -np.inf)
    iu, ju = np.triu_indices(n, 1)
    cand = (shared[iu, ju] >= config.min_shared_points) & (cos_view[iu, ju] >= np.cos(np.deg2rad(config.max_view_angle_deg)))
    for i, j in zip(iu[cand], ju[cand]):
        # Small loop over candidate pairs only; the per-pair work is vectorised over points.
        both = pts[vis[:, i] & vis[:, j]]
        ra, rb = _unit(both - centres[i]), _unit(both - centres[j])
        tri = np.degrees(np.median(np.arccos(np.clip(np.sum(ra * rb, 1), -1.0, 1.0))))
        if not config.min_triangulation_deg <= tri <= config.max_triangulation_deg:
            continue
        base = centres[j] - centres[i]
        b = np.linalg.norm(base)
        if b <= 0:
            continue
        mean_axis = _unit(axes[i] + axes[j])
        sideways = np.linalg.norm(np.cross(base / b, mean_axis))
        if sideways < config.min_sideways:
            continue
        angle_term = np.exp(-0.5 * ((tri - config.target_triangulation_deg) / config.target_triangulation_deg) ** 2)
        scores[i, j] = scores[j, i] = np.log(shared[i, j]) + np.log(angle_term) + np.log(sideways)
    chosen = {}
    for i in range(n):
        order = np.argsort(-scores[i])
        for j in order[: config.partners_per_image]:
            if np.isfinite(scores[i, j]):
                key = (min(i, j), max(i, j))
                chosen[key] = float(scores[i, j])
    pairs = sorted(((a, b, s) for (a, b), s in chosen.items()), key=lambda p: -p[2])
    return pairs[: config.max_pairs]


def _rectify(a: StereoView, b: StereoView, alpha: float):
    cv2 = deps.cv2()

    h, w = a.image.shape[:2]
    rel = b.cam_from_world @ np.linalg.inv(a.cam_from_world)  # cam_b from cam_a
    ka, kb = opencv_from_colmap_K(a.K), opencv_from_colmap_K(b.K)
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        ka, a.dist, kb, b.dist, (w, h), rel[:3, :3], rel[:3, 3].reshape(3, 1), flags=0, alpha=alpha
    )
    return r1, r2, p1, p2, q


def _local_std(image: np.ndarray, size: int) -> np.ndarray:
    """(H, W) float32 standard deviation of the grey levels in a ``size`` x ``size`` window."""
    cv2 = deps.cv2()

    g = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    m = cv2.boxFilter(g, -1, (size, size))
    m2 = cv2.boxFilter(g * g, -1, (size, size))
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


def _sgbm(left: np.ndarray, right: np.ndarray, valid_left: np.ndarray, valid_right: np.ndarray,
          min_disp: int, num_disp: int, cfg: DenseConfig) -> np.ndarray:
    """Left disparity (H, W) float32 in pixels, NaN where invalid.

    left, right : (H, W, 3) uint8 rectified images; valid_left, valid_right : (H, W) bool pixels
    that come from inside the photos. A disparity is kept when SGBM found one, the left pixel is
    textured (``min_texture``), its match lies inside the right photo and the right-view disparity
    agrees within ``lr_max_diff`` (left-right consistency).
    """
    cv2 = deps.cv2()

    bs = cfg.block_size
    h, w = left.shape[:2]
    # Pad both images so that every real pixel has its whole search range inside the row: SGBM
    # leaves the first max-disparity columns unmatched (and corrupts memory when the range does
    # not fit the row at all). The padding is cut off again below.
    pad_l, pad_r = max(min_disp + num_disp, 0) + bs, max(-min_disp, 0) + bs
    padded = [cv2.copyMakeBorder(im, 0, 0, pad_l, pad_r, cv2.BORDER_CONSTANT, value=(0, 0, 0)) for im in (left, right)]
    matcher = cv2.StereoSGBM_create(
        minDisparity=min_disp,
        numDisparities=num_disp,
        blockSize=bs,
        P1=8 * 3 * bs * bs,
        P2=32 * 3 * bs * bs,
        disp12MaxDiff=-1,
        uniquenessRatio=cfg.uniqueness_ratio,
        speckleWindowSize=cfg.speckle_window,
        speckleRange=cfg.speckle_range,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disp_l = matcher.compute(padded[0], padded[1]).astype(np.float32)[:, pad_l : pad_l + w] / 16.0
    right_matcher = cv2.ximgproc.createRightMatcher(matcher)
    disp_r = -right_matcher.compute(padded[1], padded[0]).astype(np.float32) / 16.0  # right view, padded
    valid = (disp_l >= min_disp) & valid_left
    if cfg.min_texture > 0:
        valid &= _local_std(left, bs) >= cfg.min_texture
    ys, xs = np.nonzero(valid)
    d = disp_l[ys, xs]
    xr = np.rint(xs - d).astype(np.int64)
    inside = (xr >= 0) & (xr < w)
    ok = np.zeros(len(xs), bool)
    yi, xi = ys[inside], xr[inside]
    ok[inside] = valid_right[yi, xi] & (np.abs(d[inside] - disp_r[yi, xi + pad_l]) <= cfg.lr_max_diff)
    out = np.full((h, w), np.nan, np.float32)
    out[ys[ok], xs[ok]] = d[ok]
    return out


def densify_pair(
    a: StereoView,
    b: StereoView,
    depth_range: Optional[Tuple[float, float]] = None,
    sparse_points: Optional[np.ndarray] = None,
    config: DenseConfig = DenseConfig(),
    _swapped: bool = False,
) -> Tuple[np.ndarray, np.ndarray]:
    """Dense points of one stereo pair: ``(points (P, 3) float64 world, colors (P, 3) float32 in [0, 1])``.

    The disparity search and the final depth filter use ``depth_range`` (depths along the optical
    axis of the rectified first view) or, when None, the range of ``sparse_points`` ((M, 3) world)
    in front of both cameras. Returns empty arrays when the pair cannot be matched (no depth range,
    too wide a disparity search).
    """
    cv2 = deps.cv2()

    for v in (a, b):
        if v.image.ndim != 3 or v.image.shape[2] != 3 or v.image.dtype != np.uint8:
            raise ValueError(f"view '{v.name}' image must be (H, W, 3) uint8, got {v.image.shape} {v.image.dtype}")
    if a.image.shape != b.image.shape:
        raise ValueError(f"pair images must have one size, got {a.image.shape} and {b.image.shape}")
    empty = (np.zeros((0, 3)), np.zeros((0, 3), np.float32))
    r1, r2, p1, p2, q = _rectify(a, b, config.rectify_alpha)
    vertical = abs(p2[1, 3]) > abs(p2[0, 3])
    axis = 1 if vertical else 0
    if p2[axis, 3] > 0 and not _swapped:
        # The second view is left of (above) the first: swap, SGBM matches the left view against
        # the right one. Both rectified views share one orientation, so a depth range holds for either.
        return densify_pair(b, a, depth_range, sparse_points, config, _swapped=True)
    f_rect = float(p1[0, 0])
    baseline = float(abs(p2[axis, 3]) / f_rect)
    if depth_range is None:
        if sparse_points is None or len(sparse_points) == 0:
            return empty
        pa = apply_transform(a.cam_from_world, sparse_points)
        pb = apply_transform(b.cam_from_world, sparse_points)
        z = (pa @ r1.T)[:, 2][(pa[:, 2] > 0) & (pb[:, 2] > 0)]
        if len(z) < 5:
            return empty
        depth_range = (float(np.percentile(z, 2)), float(np.percentile(z, 98)))
    z_lo = max(depth_range[0] * (1.0 - config.depth_margin), 1e-9)
    z_hi = depth_range[1] * (1.0 + config.depth_margin)
    # Without CALIB_ZERO_DISPARITY OpenCV shifts the principal points to centre the common view of
    # converging cameras; a point at depth z then has disparity f * B / z + (c1 - c2).
    offset = float(p1[axis, 2] - p2[axis, 2])
    d_lo, d_hi = f_rect * baseline / z_hi + offset, f_rect * baseline / z_lo + offset
    min_disp = int(np.floor(d_lo))
    num_disp = int(16 * np.ceil(max(d_hi - min_disp + 1, 16) / 16))
    h, w = a.image.shape[:2]
    search_width = h if vertical else w
    if num_disp > config.max_disparities or abs(min_disp) + num_disp > 2 * search_width:
        log.debug("pair %s/%s skipped: disparity search [%d, %d) too wide (max %d, width %d)",
                  a.name, b.name, min_disp, min_disp + num_disp, config.max_disparities, search_width)
        return empty
    ka, kb = opencv_from_colmap_K(a.K), opencv_from_colmap_K(b.K)
    m1 = cv2.initUndistortRectifyMap(ka, a.dist, r1, p1, (w, h), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(kb, b.dist, r2, p2, (w, h), cv2.CV_32FC1)
    left = cv2.remap(a.image, m1[0], m1[1], cv2.INTER_LINEAR)
    right = cv2.remap(b.image, m2[0], m2[1], cv2.INTER_LINEAR)
    # Pixels that come from inside each photo, shrunk by the block size (no matches on the border).
    ones = np.full((h, w), 255, np.uint8)
    kernel = np.ones((config.block_size, config.block_size), np.uint8)
    mask_l = cv2.erode(cv2.remap(ones, m1[0], m1[1], cv2.INTER_NEAREST), kernel) > 0
    mask_r = cv2.erode(cv2.remap(ones, m2[0], m2[1], cv2.INTER_NEAREST), kernel) > 0
    if vertical:
        # SGBM searches along rows: transpose so the vertical baseline becomes horizontal.
        tr = lambda im: np.ascontiguousarray(np.swapaxes(im, 0, 1))  # noqa: E731
        disp = _sgbm(tr(left), tr(right), tr(mask_l), tr(mask_r), min_disp, num_disp, config).T
    else:
        disp = _sgbm(left, right, mask_l, mask_r, min_disp, num_disp, config)
    ys, xs = np.nonzero(np.isfinite(disp))
    pix = np.stack([xs, ys, disp[ys, xs]], axis=1).astype(np.float64).reshape(-1, 1, 3)
    pts_rect = cv2.perspectiveTransform(pix, q).reshape(-1, 3) if len(pix) else np.zeros((0, 3))
    good_z = (pts_rect[:, 2] >= z_lo) & (pts_rect[:, 2] <= z_hi)
    pts_rect = pts_rect[good_z]
    colors = left[ys, xs][good_z][:, ::-1].astype(np.float32) / 255.0
    pts_cam = pts_rect @ r1  # rectified -> first camera: x_cam = R1^T x_rect
    pts_world = apply_transform(np.linalg.inv(a.cam_from_world), pts_cam)
    log.debug("pair %s/%s: %d points", a.name, b.name, len(pts_world))
    return pts_world, colors


def fuse_points(
    points: Sequence[np.ndarray], colors: Sequence[np.ndarray], voxel: float, config: DenseConfig = DenseConfig()
) -> PointCloud:
    """Fuse pair clouds into one: Open3D voxel downsample (``voxel`` > 0) + statistical outliers.

    points : list of (P_k, 3) float64; colors : list of (P_k, 3) float32 in [0, 1].
    """
    o3d = deps.open3d()

    pts = np.concatenate([np.asarray(p, np.float64).reshape(-1, 3) for p in points]) if points else np.zeros((0, 3))
    col = np.concatenate([np.asarray(c, np.float64).reshape(-1, 3) for c in colors]) if colors else np.zeros((0, 3))
    if len(pts) != len(col):
        raise ValueError(f"points and colors must match, got {pts.shape} and {col.shape}")
    if len(pts) == 0:
        return PointCloud(np.zeros((0, 3)), colors=np.zeros((0, 3), np.float32), units="sfm")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pcd.colors = o3d.utility.Vector3dVector(col)
    if voxel > 0:
        pcd = pcd.voxel_down_sample(voxel)
    if len(pcd.points) > config.outlier_neighbors:
        pcd, _ = pcd.remove_statistical_outlier(config.outlier_neighbors, config.outlier_std_ratio)
    return PointCloud(np.asarray(pcd.points), colors=np.asarray(pcd.colors, np.float32), units="sfm")


def robust_diagonal(points: np.ndarray) -> float:
    """Diagonal of the 2nd-98th percentile box of ``points`` (M, 3) (0 for fewer than 2 points)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if len(p) < 2:
        return 0.0
    return float(np.linalg.norm(np.percentile(p, 98, axis=0) - np.percentile(p, 2, axis=0)))


def densify_views(
    views: Sequence[StereoView], points, visibility, config: DenseConfig = DenseConfig()
) -> Tuple[PointCloud, List[Tuple[str, str, int]]]:
    """Densify N views: select pairs, match each, fuse.

    views : N :class:`StereoView`; points : (M, 3) float64 sparse points in the world;
    visibility : (M, N) bool. Returns the fused cloud and ``[(name_a, name_b, n_points), ...]``.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    vis = np.asarray(visibility, bool)
    pairs = select_pairs(np.stack([v.cam_from_world for v in views]), pts, vis, config)
    all_p, all_c, used = [], [], []
    for i, j, _ in pairs:
        if views[i].image.shape != views[j].image.shape:
            continue
        both = pts[vis[:, i] & vis[:, j]]
        p, c = densify_pair(views[i], views[j], sparse_points=both, config=config)
        used.append((views[i].name, views[j].name, len(p)))
        all_p.append(p)
        all_c.append(c)
    voxel = config.voxel_fraction * robust_diagonal(pts)
    return fuse_points(all_p, all_c, voxel, config), used


def load_view(path, K, dist, cam_from_world, max_image_size: int, name: str = "",
              camera_size: Optional[Tuple[int, int]] = None) -> StereoView:
    """Read an image (OpenCV), resize it so its long side is at most ``max_image_size`` and scale K.

    K : (3, 3) COLMAP-convention intrinsics for an image of ``camera_size`` (width, height; default:
    the file's own size). Raises InputError when the image cannot be read.
    """
    cv2 = deps.cv2()

    # The stored pixels, as COLMAP saw them: OpenCV would otherwise apply the EXIF orientation.
    img = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if img is None:
        raise InputError("cannot read the image for densification", path)
    h, w = img.shape[:2]
    cw, ch = camera_size if camera_size is not None else (w, h)
    s = min(1.0, max_image_size / max(h, w))
    nw, nh = max(1, int(round(w * s))), max(1, int(round(h * s)))
    if (nw, nh) != (w, h):
        img = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
    if (nw, nh) != (cw, ch):
        K = scale_K(K, nw / cw, nh / ch)
    return StereoView(img, np.asarray(K, np.float64), np.asarray(dist, np.float64),
                      np.asarray(cam_from_world, np.float64), name)


__all__ = [
    "DenseConfig",
    "StereoView",
    "select_pairs",
    "densify_pair",
    "fuse_points",
    "robust_diagonal",
    "densify_views",
    "load_view",
]
