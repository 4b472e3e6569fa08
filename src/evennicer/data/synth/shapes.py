"""Watertight triangle meshes of the scene primitives, built in each primitive's own frame.

Every builder returns ``(vertices (V, 3) float64, triangles (T, 3) int64, part (T,) int8)``.
``part`` tells the texturer which face a triangle belongs to:

* 0..5: box faces -x, +x, -y, +y, -z, +z (``2 * axis + (sign > 0)``)
* 6: cylinder side, 7: cylinder bottom cap, 8: cylinder top cap
* 9: sphere

Planar faces are regular grids (edge about ``edge`` metres) so the ground-truth mesh can carry
vertex colours; curved surfaces are tessellated at a fixed angular step (``SEG_EDGE``) whatever
``edge`` is, so a coarse mesh (large ``edge``, for ray casting) and the fine ground-truth mesh are
the same surface: ``edge`` only subdivides planar facets. Shared edges use identical vertex
coordinates and are merged, so each primitive is a closed 2-manifold.
"""

from __future__ import annotations

import functools

import numpy as np

PART_CYL_SIDE, PART_CYL_BOTTOM, PART_CYL_TOP, PART_SPHERE = 6, 7, 8, 9
SEG_EDGE = 0.04  # metres: angular tessellation of curved surfaces, independent of ``edge``


@functools.lru_cache(maxsize=256)
def _grid(n_a: int, n_b: int) -> np.ndarray:
    """Triangles (2 * n_a * n_b, 3) of an (n_a + 1) x (n_b + 1) vertex grid, index a * (n_b+1) + b,
    counter-clockwise in the (a, b) plane. Cached: treat as read-only."""
    i00 = (np.arange(n_a)[:, None] * (n_b + 1) + np.arange(n_b)[None, :]).ravel()
    i10 = i00 + (n_b + 1)
    i01 = i00 + 1
    i11 = i10 + 1
    out = np.concatenate([np.stack([i00, i10, i11], 1), np.stack([i00, i11, i01], 1)])
    out.setflags(write=False)
    return out


def merge_vertices(
    v: np.ndarray, f: np.ndarray, part: np.ndarray, tol: float = 1e-7
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (by rounding) and drop triangles that became degenerate."""
    keys = np.round(v / tol).astype(np.int64)
    _, first, inv = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    f2 = inv[f]
    ok = (f2[:, 0] != f2[:, 1]) & (f2[:, 1] != f2[:, 2]) & (f2[:, 0] != f2[:, 2])
    return v[first], f2[ok], part[ok]


def box_mesh(size, edge: float = 0.08, inward: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Axis-aligned box of full extents ``size`` (3,) centred at the origin. ``inward`` flips the
    winding so normals point inside (the room shell)."""
    size = np.asarray(size, dtype=np.float64)
    h = size / 2
    n = np.maximum(1, np.ceil(size / edge).astype(int))
    verts, tris, parts = [], [], []
    base = 0
    for axis in range(3):
        a_ax, b_ax = [k for k in range(3) if k != axis]
        for sign in (-1.0, 1.0):
            ga = np.linspace(-h[a_ax], h[a_ax], n[a_ax] + 1)
            gb = np.linspace(-h[b_ax], h[b_ax], n[b_ax] + 1)
            v = np.empty(((n[a_ax] + 1) * (n[b_ax] + 1), 3))
            v[:, a_ax] = np.repeat(ga, n[b_ax] + 1)
            v[:, b_ax] = np.tile(gb, n[a_ax] + 1)
            v[:, axis] = sign * h[axis]
            t = _grid(int(n[a_ax]), int(n[b_ax]))
            # _grid winds counter-clockwise in (a, b): its normal is +e_axis for axis 0 and 2
            # ((y, z) -> +x, (x, y) -> +z) and -e_axis for axis 1 ((x, z) -> -y)
            outward = (1.0 if axis != 1 else -1.0) * sign > 0
            if outward == inward:
                t = t[:, ::-1]
            verts.append(v)
            tris.append(t + base)
            parts.append(np.full(len(t), 2 * axis + (sign > 0), dtype=np.int8))
            base += len(v)
    return merge_vertices(np.concatenate(verts), np.concatenate(tris), np.concatenate(parts))


def _n_seg(radius: float, edge: float) -> int:
    return int(np.clip(np.ceil(2 * np.pi * radius / edge), 24, 96))


def cylinder_mesh(
    radius: float, height: float, edge: float = 0.08
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed cylinder, axis z, centred at the origin."""
    ns = _n_seg(radius, SEG_EDGE)
    nh = max(1, int(np.ceil(height / edge)))
    nr = max(1, int(np.ceil(radius / edge)))
    ang = np.arange(ns + 1) * (2 * np.pi / ns)
    ang[-1] = 0.0  # close the seam with bit-identical coordinates
    ca, sa = np.cos(ang), np.sin(ang)
    zs = np.linspace(-height / 2, height / 2, nh + 1)
    # side: grid over (angle, z)
    A, Z = np.meshgrid(np.arange(ns + 1), zs, indexing="ij")
    side = np.stack([radius * ca[A.ravel()], radius * sa[A.ravel()], Z.ravel()], 1)
    t_side = _grid(ns, nh)
    verts, tris, parts = [side], [t_side], [np.full(len(t_side), PART_CYL_SIDE, np.int8)]
    base = len(side)
    for zc, part in ((-height / 2, PART_CYL_BOTTOM), (height / 2, PART_CYL_TOP)):
        rs = np.linspace(0.0, radius, nr + 1)
        R, A2 = np.meshgrid(rs, np.arange(ns + 1), indexing="ij")
        cap = np.stack([R.ravel() * ca[A2.ravel()], R.ravel() * sa[A2.ravel()], np.full(R.size, zc)], 1)
        t = _grid(nr, ns)
        verts.append(cap)
        tris.append(t + base)
        parts.append(np.full(len(t), part, np.int8))
        base += len(cap)
    v, f, p = merge_vertices(np.concatenate(verts), np.concatenate(tris), np.concatenate(parts))
    return v, *_orient_outward(v, f, p)


def sphere_mesh(radius: float, edge: float = 0.08) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """UV sphere centred at the origin (poles merged)."""
    ns = _n_seg(radius, SEG_EDGE)
    nl = max(8, ns // 2)
    lon = np.arange(ns + 1) * (2 * np.pi / ns)
    lon[-1] = 0.0
    lat = np.linspace(-np.pi / 2, np.pi / 2, nl + 1)
    L, A = np.meshgrid(lat, lon, indexing="ij")
    cl = np.cos(L)
    cl[0], cl[-1] = 0.0, 0.0
    v = np.stack([radius * cl * np.cos(A), radius * cl * np.sin(A), radius * np.sin(L)], -1).reshape(-1, 3)
    f = _grid(nl, ns)
    v, f, p = merge_vertices(v, f, np.full(len(f), PART_SPHERE, np.int8))
    return v, *_orient_outward(v, f, p)


def _orient_outward(v: np.ndarray, f: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flip triangles whose normal points towards the origin (convex shapes centred at 0)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    c = v[f].mean(1)
    flip = (n * c).sum(1) < 0
    f = f.copy()
    f[flip] = f[flip][:, ::-1]
    return f, p


def yaw_matrix(yaw: float) -> np.ndarray:
    """(3, 3) rotation about world z by ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def primitive_mesh(prim: dict, edge: float = 0.08) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mesh of a primitive spec (``kind``, ``size``, ``center``, ``yaw``) in world coordinates."""
    kind = prim["kind"]
    size = prim["size"]
    if kind == "box":
        v, f, p = box_mesh(size, edge)
    elif kind == "room":
        v, f, p = box_mesh(size, edge, inward=True)
    elif kind == "cylinder":
        v, f, p = cylinder_mesh(size[0] / 2, size[2], edge)
    elif kind == "sphere":
        v, f, p = sphere_mesh(size[0] / 2, edge)
    else:
        raise ValueError(f"unknown primitive kind {kind!r}")
    R = yaw_matrix(prim.get("yaw", 0.0))
    return v @ R.T + np.asarray(prim["center"], dtype=np.float64), f, p
