"""Single meshes made of many connected components, as ShapeNet models often are.

A ShapeNet chair is one ``model_normalized.obj`` whose slats, spindles, screws and trim are hundreds
of separate connected pieces, each with its vertices duplicated along UV seams. This module builds
such a mesh on purpose (seeded): a chair-like assembly of ``n_components`` boxes — legs stacked
from overlapping segments, a seat of crossing slats, a back of spindles and rails, and many small
bolts sitting half-sunk into the larger pieces. Every box is its own connected component (pieces
overlap or interpenetrate but never share an edge), so segmentation must find exactly
``n_components`` pieces with the generated boxes. It is the input of the ingest scaling test and
benchmark (``benchmarks/bench_ingest.py``).

Each box has its long axis cut into two segments and every face carries its own vertices (seams), so
a box has 32 vertices and 20 triangles: 1,000 components make a 32,000-vertex mesh.

Conventions: Z up, metres, the chair about 0.5 x 0.5 x 0.9.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from scan2cad_jrd.structures.cad_source import PartMesh

KINDS = ("leg", "seat_slat", "back_slat", "bolt")


class FragmentedMesh(NamedTuple):
    """mesh : the single mesh of all components; lo, hi : (n, 3) float64 box of each component (in
    the order their faces appear in the mesh); kind : (n,) int64 index into :data:`KINDS`."""

    mesh: PartMesh
    lo: np.ndarray
    hi: np.ndarray
    kind: np.ndarray


def _face_grid(nu: int, origin, du, dv):
    """Vertices ((nu+1)*2, 3) and faces (2*nu, 3) of a quad strip from ``origin`` spanned by
    ``nu`` steps of ``du`` and one of ``dv`` (counter-clockwise seen from ``du x dv``)."""
    i = np.arange(nu + 1)
    v = np.concatenate([origin + i[:, None] * du, origin + i[:, None] * du + dv])
    a, b = i[:-1], i[:-1] + 1
    c, d = b + nu + 1, a + nu + 1
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return v, f


def _template(segments: int = 2):
    """A unit box [0, 1]^3 with its x axis cut into ``segments``, one vertex set per face.

    Returns vertices (V, 3) float64 and faces (F, 3) int64 with outward winding.
    """
    ex, ey, ez = np.eye(3)
    z = np.zeros(3)
    step = ex / segments
    quads = [
        _face_grid(segments, z, step, ey),            # z = 0 (winding fixed below)
        _face_grid(segments, ez, step, ey),           # z = 1
        _face_grid(segments, z, step, ez),            # y = 0
        _face_grid(segments, ey, step, ez),           # y = 1
        _face_grid(1, z, ey, ez),                     # x = 0
        _face_grid(1, ex, ey, ez),                    # x = 1
    ]
    verts, faces, off = [], [], 0
    for v, f in quads:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    v = np.concatenate(verts)
    f = np.concatenate(faces)
    # outward winding: the normal must point away from the box centre
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", n, tri.mean(1) - 0.5) < 0
    f[inward] = f[inward][:, ::-1]
    return v, f


def _boxes(lo: np.ndarray, hi: np.ndarray, long_axis: np.ndarray, template):
    """One mesh of boxes ``[lo, hi]`` ((n, 3) each), the template's x axis along ``long_axis`` ((n,) int)."""
    tv, tf = template
    n = len(lo)
    # template axis k -> world axis perms[a][k]; cyclic permutations keep the winding
    perms = np.array([[0, 1, 2], [1, 2, 0], [2, 0, 1]])
    local = np.empty((n, len(tv), 3))
    for a in range(3):
        placed = np.empty((len(tv), 3))
        placed[:, perms[a]] = tv
        local[long_axis == a] = placed
    v = lo[:, None, :] + local * (hi - lo)[:, None, :]
    f = tf[None, :, :] + (np.arange(n) * len(tv))[:, None, None]
    return v.reshape(-1, 3), f.reshape(-1, 3)


def fragmented_chair(n_components: int = 1000, *, seed: int = 0) -> FragmentedMesh:
    """A chair-like single mesh of ``n_components`` (>= 16) box components (see the module doc).

    About a quarter of the components are structural (legs of stacked segments, crossing seat slats,
    back spindles and rails), the rest small bolts (4-8 mm cubes) half-sunk into them. Deterministic
    in ``seed``.
    """
    if n_components < 16:
        raise ValueError(f"n_components must be >= 16, got {n_components}")
    rng = np.random.default_rng(seed)
    n_struct = max(12, n_components // 4)
    per_leg = max(1, round(0.12 * n_struct / 4))
    n_seat = max(4, round(0.45 * n_struct))
    n_back = n_struct - 4 * per_leg - n_seat
    n_bolt = n_components - n_struct
    lo, hi, axis, kind = [], [], [], []

    def add(low, h, ax, k):
        lo.append(np.asarray(low, np.float64).reshape(-1, 3))
        hi.append(np.asarray(h, np.float64).reshape(-1, 3))
        axis.append(np.broadcast_to(np.asarray(ax, np.int64), (len(lo[-1]),)))
        kind.append(np.full(len(lo[-1]), k, np.int64))

    seat_z0, seat_z1 = 0.42, 0.46
    # legs: per_leg segments stacked along z from the floor into the seat, each overlapping the next
    seg = seat_z0 + 0.01
    edges = np.linspace(0.0, seg, per_leg + 1)
    z0 = edges[:-1] - np.where(np.arange(per_leg) > 0, 0.004, 0.0)
    z1 = edges[1:]
    for x, y in ((-0.22, -0.22), (0.22, -0.22), (-0.22, 0.22), (0.22, 0.22)):
        w = 0.016 + rng.uniform(-0.002, 0.002, per_leg)
        cx = x + rng.uniform(-0.001, 0.001, per_leg)
        cy = y + rng.uniform(-0.001, 0.001, per_leg)
        add(np.stack([cx - w, cy - w, z0], 1), np.stack([cx + w, cy + w, z1], 1), 2, 0)
    # seat: slats along x in a lower layer crossing slats along y in an upper layer
    nx = n_seat // 2
    ny = n_seat - nx
    for count, ax, zl in ((nx, 0, (seat_z0, seat_z0 + 0.025)), (ny, 1, (seat_z1 - 0.025, seat_z1))):
        c = np.linspace(-0.24, 0.24, count) + rng.uniform(-0.001, 0.001, count)
        half_w = 0.45 * 0.48 / count + rng.uniform(0.0, 0.0005, count)
        length = 0.25 + rng.uniform(-0.003, 0.003, count)
        low = np.zeros((count, 3))
        h = np.zeros((count, 3))
        low[:, ax], h[:, ax] = -length, length
        o = 1 - ax
        low[:, o], h[:, o] = c - half_w, c + half_w
        low[:, 2] = zl[0] + rng.uniform(0, 0.001, count)
        h[:, 2] = zl[1] - rng.uniform(0, 0.001, count)
        add(low, h, ax, 1)
    # back: vertical spindles from inside the seat up, crossed by horizontal rails
    n_rail = max(1, n_back // 4)
    n_spindle = n_back - n_rail
    xs = np.linspace(-0.22, 0.22, n_spindle) + rng.uniform(-0.001, 0.001, n_spindle)
    hw = 0.4 * 0.44 / n_spindle + rng.uniform(0.0, 0.0005, n_spindle)
    top = 0.88 + rng.uniform(-0.01, 0.01, n_spindle)
    add(np.stack([xs - hw, np.full(n_spindle, 0.215), np.full(n_spindle, seat_z1 - 0.01)], 1),
        np.stack([xs + hw, np.full(n_spindle, 0.235), top], 1), 2, 2)
    zr = np.linspace(0.5, 0.86, n_rail) + rng.uniform(-0.002, 0.002, n_rail)
    hr = 0.4 * 0.36 / n_rail + rng.uniform(0.0, 0.0005, n_rail)
    add(np.stack([np.full(n_rail, -0.245), np.full(n_rail, 0.228), zr - hr], 1),
        np.stack([np.full(n_rail, 0.245), np.full(n_rail, 0.245), zr + hr], 1), 0, 2)
    lo_s, hi_s = np.concatenate(lo), np.concatenate(hi)
    # bolts: small cubes centred on a random point of a random structural box's surface
    host = rng.integers(0, len(lo_s), n_bolt)
    u = rng.uniform(0.0, 1.0, (n_bolt, 3))
    face_axis = rng.integers(0, 3, n_bolt)
    u[np.arange(n_bolt), face_axis] = rng.integers(0, 2, n_bolt)
    centre = lo_s[host] + u * (hi_s[host] - lo_s[host])
    half = rng.uniform(0.002, 0.004, (n_bolt, 1))
    add(centre - half, centre + half, rng.integers(0, 3, n_bolt), 3)

    lo_all, hi_all = np.concatenate(lo), np.concatenate(hi)
    v, f = _boxes(lo_all, hi_all, np.concatenate(axis), _template(2))
    mesh = PartMesh(v, f, "fragmented_chair", "part")
    return FragmentedMesh(mesh, lo_all, hi_all, np.concatenate(kind))
