"""A procedural scene: primitives -> one Open3D ray-casting scene, textures, ground-truth mesh.

A scene spec is a JSON-serialisable dict::

    {"room": [W, D, H], "primitives": [prim, ...]}

with each ``prim`` = ``{"name", "kind": room|box|cylinder|sphere, "center": [x, y, z],
"size": [sx, sy, sz] (full extents; cylinder/sphere: diameter, diameter, height),
"yaw": radians about world z, "tex": texture | "faces": [texture per face]}``. Box and room
faces are ordered -x, +x, -y, +y, -z, +z; cylinder faces side, bottom, top. World frame: z up,
floor at z = 0, room centred on x = y = 0.

Rendering casts k x k rays per pixel (regular sub-pixel grid) for the colour, which is their
mean; depth is the z-depth of the ray through the pixel centre (exact, one ray), cast separately
when k is even. Ray directions have camera-frame z = 1, so the hit parameter is the z-depth.
A render is split into bands of pixel rows, each cast (Open3D, one thread per call) and textured
(Numba kernels: hit point -> face coordinates and shading -> texture, grouped by texture type)
on its own task of a small thread pool; the NumPy ``_colour_numpy`` is the reference the kernels
are tested against.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c
from numba import njit

from ...geometry import PinholeCamera
from .shapes import PART_CYL_BOTTOM, PART_CYL_SIDE, PART_CYL_TOP, primitive_mesh, yaw_matrix
from .textures import albedo, pack_textures, shade_grouped

COLOUR_THREADS = 2  # casting and texturing of one render run on this many threads
CHUNKS_PER_THREAD = 2  # bands of pixel rows per thread (balances costly and cheap parts of the image)
CAST_THREADS = 1  # Open3D threads per band's cast (it holds the GIL meanwhile; 0: Open3D's choice)
_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=COLOUR_THREADS, thread_name_prefix="synth-colour")
        return _POOL


MESH_EDGE = 0.08  # metres, grid edge of planar faces in the ground-truth mesh
RAYCAST_EDGE = 1e3  # planar faces are not subdivided in the ray-casting mesh
_LIGHTS = np.array([[0.35, 0.55, 0.76], [-0.62, -0.25, 0.35], [0.2, -0.3, -0.93]])
_LIGHTS = (_LIGHTS / np.linalg.norm(_LIGHTS, axis=1, keepdims=True)).astype(np.float32)
_LIGHT_W = np.array([0.36, 0.16, 0.22], dtype=np.float32)  # key light from above, fill, floor bounce
_AMBIENT = np.float32(0.52)
_S_AX = np.array([1, 0, 0])
_T_AX = np.array([2, 2, 1])


def rotate(p: np.ndarray, R: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """p (M, 3) @ R.T without BLAS (a (M,3)x(3,3) BLAS call oversubscribes threads on busy machines)."""
    R = R.astype(p.dtype, copy=False)
    out = np.multiply(p[:, 0:1], R[:, 0], out=out)
    out += p[:, 1:2] * R[:, 1]
    out += p[:, 2:3] * R[:, 2]
    return out


def shading(normals: np.ndarray) -> np.ndarray:
    """View-independent Lambertian shading (M,) of world normals (M, 3): ambient + two lights."""
    return _AMBIENT + (np.clip(rotate(normals, _LIGHTS), 0.0, None) * _LIGHT_W).sum(1)


def _face_coords(
    kind: str, size, p: np.ndarray, part: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Surface coordinates s, t (M,) in metres and the local normal (M, 3) of local points p (M, 3)
    on a primitive of ``kind``; ``part`` (M,) from :mod:`.shapes`."""
    m = len(p)
    n = np.zeros((m, 3), dtype=p.dtype)
    rows = np.arange(m)
    if kind in ("box", "room"):
        axis = part.astype(np.int64) // 2
        sign = np.where(part % 2 == 1, 1.0, -1.0)
        s = p[rows, _S_AX[axis]]
        t = p[rows, _T_AX[axis]]
        n[rows, axis] = -sign if kind == "room" else sign
        return s, t, n
    if kind == "cylinder":
        r = size[0] / 2
        side = part == PART_CYL_SIDE
        ang = np.arctan2(p[:, 1], p[:, 0])
        s = np.where(side, ang * r, p[:, 0])
        t = np.where(side, p[:, 2], p[:, 1])
        rad = np.maximum(np.hypot(p[:, 0], p[:, 1]), 1e-12)
        n[:, 0] = np.where(side, p[:, 0] / rad, 0.0)
        n[:, 1] = np.where(side, p[:, 1] / rad, 0.0)
        n[:, 2] = np.where(part == PART_CYL_TOP, 1.0, np.where(part == PART_CYL_BOTTOM, -1.0, 0.0))
        return s, t, n
    if kind == "sphere":
        r = size[0] / 2
        rad = np.maximum(np.linalg.norm(p, axis=1), 1e-12)
        s = np.arctan2(p[:, 1], p[:, 0]) * r
        t = np.arcsin(np.clip(p[:, 2] / rad, -1, 1)) * r
        return s, t, p / rad[:, None]
    raise ValueError(f"unknown primitive kind {kind!r}")


def _face_slot(kind: str, part: np.ndarray) -> np.ndarray:
    """Index into a primitive's ``faces`` list for each part."""
    if kind in ("box", "room"):
        return part.astype(np.int64)
    if kind == "cylinder":
        return np.where(part == PART_CYL_SIDE, 0, np.where(part == PART_CYL_BOTTOM, 1, 2))
    return np.zeros(len(part), np.int64)


_GEO_CODES = {"box": 0, "room": 1, "cylinder": 2, "sphere": 3}
_F = np.float32


# per-slot geometry row (float64; float32 values stored exactly): kind, yawed, centre (3),
# world->local rotation (3x3, row-major), local->world rotation (3x3), radius, face shading (6)
_G_KIND, _G_YAW, _G_CTR, _G_RL, _G_RW, _G_RAD, _G_SHADE, _G_N = 0, 1, 2, 5, 14, 23, 24, 30
_JIT = {"nogil": True, "cache": True, "error_model": "numpy"}
_BLOCK = 1024  # pixels per pass of the colour kernel


@njit(**_JIT)
def _shade(n0, n1, n2, geo, k):
    """:func:`shading` of the local normal (n0, n1, n2) float32 turned to the world by slot ``k``'s
    rotation."""
    w0 = (n0 * _F(geo[k, _G_RW]) + n1 * _F(geo[k, _G_RW + 1])) + n2 * _F(geo[k, _G_RW + 2])
    w1 = (n0 * _F(geo[k, _G_RW + 3]) + n1 * _F(geo[k, _G_RW + 4])) + n2 * _F(geo[k, _G_RW + 5])
    w2 = (n0 * _F(geo[k, _G_RW + 6]) + n1 * _F(geo[k, _G_RW + 7])) + n2 * _F(geo[k, _G_RW + 8])
    acc = _F(0.0)
    for i in range(3):
        lt = (w0 * _LIGHTS[i, 0] + w1 * _LIGHTS[i, 1]) + w2 * _LIGHTS[i, 2]
        acc += max(lt, _F(0.0)) * _LIGHT_W[i]
    return _AMBIENT + acc


@njit(**_JIT)
def _curved(lx, ly, lz, k, part, geo):
    """s, t, shading of a local point on a cylinder or sphere (the rarer, costlier case)."""
    r = _F(geo[k, _G_RAD])
    if geo[k, _G_KIND] == 2.0:  # cylinder
        side = part == PART_CYL_SIDE
        if side:
            s = np.arctan2(ly, lx) * r
            t = lz
        else:
            s = lx
            t = ly
        h = max(np.hypot(lx, ly), _F(1e-12))
        n0 = lx / h if side else _F(0.0)
        n1 = ly / h if side else _F(0.0)
        n2 = _F(1.0) if part == PART_CYL_TOP else (_F(-1.0) if part == PART_CYL_BOTTOM else _F(0.0))
    else:  # sphere
        h = max(np.sqrt((lx * lx + ly * ly) + lz * lz), _F(1e-12))
        s = np.arctan2(ly, lx) * r
        t = np.arcsin(min(max(lz / h, _F(-1.0)), _F(1.0))) * r
        n0, n1, n2 = lx / h, ly / h, lz / h
    return s, t, _shade(n0, n1, n2, geo, k)


@njit(**_JIT, inline="always")
def _surface(x, y, z, k, part, geo):
    """Surface coordinates s, t and shading (float32) of the world point (x, y, z) float32 on
    texture slot ``k``, face ``part``: :func:`_face_coords` and :func:`shading` for one point, in the
    same float32 operations. ``geo``: :meth:`Scene._slot_geometry`."""
    lx = x - _F(geo[k, _G_CTR])
    ly = y - _F(geo[k, _G_CTR + 1])
    lz = z - _F(geo[k, _G_CTR + 2])
    if geo[k, _G_YAW] != 0.0:
        m = _G_RL
        ax = (lx * _F(geo[k, m]) + ly * _F(geo[k, m + 1])) + lz * _F(geo[k, m + 2])
        ay = (lx * _F(geo[k, m + 3]) + ly * _F(geo[k, m + 4])) + lz * _F(geo[k, m + 5])
        az = (lx * _F(geo[k, m + 6]) + ly * _F(geo[k, m + 7])) + lz * _F(geo[k, m + 8])
        lx, ly, lz = ax, ay, az
    if geo[k, _G_KIND] <= 1.0:  # box, room: s, t = the two in-face axes (_S_AX, _T_AX)
        axis = part >> 1  # part // 2 (part >= 0); a 64-bit division costs more than the rest here
        s = ly if axis == 0 else lx
        t = lz if axis < 2 else ly
        return s, t, _F(geo[k, _G_SHADE + part])
    return _curved(lx, ly, lz, k, part, geo)


@njit(**_JIT)
def _colour_points(pts, slot, part, geo, tex, out):
    """out (N, 3) float32 = shaded colours of world points pts (N, 3) float32 on slots, parts (N,)."""
    code, par, shp, nshp, table = tex
    n = len(pts)
    s = np.empty(n, np.float32)
    t = np.empty(n, np.float32)
    sh = np.empty(n, np.float32)
    for i in range(n):
        s[i], t[i], sh[i] = _surface(pts[i, 0], pts[i, 1], pts[i, 2], slot[i], part[i], geo)
    shade_grouped(slot, s, t, sh, code, par, shp, nshp, table, out)


@njit(**_JIT)
def _colour_pixels(o, t_hit, rays, prim, kk, hw, p0, p1, tri_slot, tri_part, geo, tex, out):
    """Anti-aliased colour of pixels p0..p1: out[p] (float32, 3) = mean of the colours of the kk
    sub-pixel rays j * hw + p (0 for a miss), summed in ray order as NumPy's mean over axis 0.
    o (3,) float32 camera centre, t_hit (R,) float32 (inf: miss), rays (R, 6) float32 with the world
    directions in columns 3..5, prim (R,) triangle ids; geo, tex: Scene._geo, Scene._tex. Pixels go
    in blocks of _BLOCK, so the per-ray buffers stay in cache."""
    code, par, shp, nshp, table = tex
    n = kk * _BLOCK
    slot = np.empty(n, np.int64)
    s = np.empty(n, np.float32)
    t = np.empty(n, np.float32)
    sh = np.empty(n, np.float32)
    col = np.empty((n, 3), np.float32)
    for b0 in range(p0, p1, _BLOCK):
        m = min(_BLOCK, p1 - b0)
        for j in range(kk):
            for i in range(m):
                q = j * hw + b0 + i
                r = j * m + i
                th = t_hit[q]
                col[r, 0] = col[r, 1] = col[r, 2] = _F(0.0)
                if np.isfinite(th):
                    tri = prim[q]
                    k = tri_slot[tri]
                    slot[r] = k
                    s[r], t[r], sh[r] = _surface(o[0] + th * rays[q, 3], o[1] + th * rays[q, 4],
                                                 o[2] + th * rays[q, 5], k, tri_part[tri], geo)
                else:
                    slot[r] = -1
        shade_grouped(slot[: kk * m], s, t, sh, code, par, shp, nshp, table, col)
        for i in range(m):
            cr = _F(0.0)
            cg = _F(0.0)
            cb = _F(0.0)
            for j in range(kk):
                cr += col[j * m + i, 0]
                cg += col[j * m + i, 1]
                cb += col[j * m + i, 2]
            out[b0 + i, 0] = _F(np.float64(cr) / kk)
            out[b0 + i, 1] = _F(np.float64(cg) / kk)
            out[b0 + i, 2] = _F(np.float64(cb) / kk)


@njit(**_JIT)
def _fill_rays(dirs, R, o, buf):
    """buf (N, 6) float32 = rays from o (3,) float32 along R (3, 3) float32 @ dirs (N, 3) float32, in
    the float32 operations of :meth:`Scene.cast`."""
    for q in range(len(dirs)):
        d0, d1, d2 = dirs[q, 0], dirs[q, 1], dirs[q, 2]
        buf[q, 0] = o[0]
        buf[q, 1] = o[1]
        buf[q, 2] = o[2]
        for i in range(3):
            buf[q, 3 + i] = (d0 * R[i, 0] + d1 * R[i, 1]) + d2 * R[i, 2]


class Scene:
    """Geometry, textures and (optionally) the camera trajectory of one synthetic scene.

    Attributes: ``spec`` (the scene dict), ``room`` [W, D, H], ``bound`` [[x0,x1],[y0,y1],[z0,z1]],
    ``camera`` (PinholeCamera | None), ``timestamps`` (N,) | None, ``trajectory`` | None.
    """

    def __init__(
        self,
        spec: dict,
        trajectory=None,
        camera: PinholeCamera | None = None,
        timestamps: np.ndarray | None = None,
        bound_margin: float = 0.1,
    ):
        self.spec = spec
        self.room = [float(x) for x in spec["room"]]
        W, D, H = self.room
        m = bound_margin
        self.bound = [[-W / 2 - m, W / 2 + m], [-D / 2 - m, D / 2 + m], [-m, H + m]]
        self.trajectory = trajectory
        self.camera = camera
        self.timestamps = None if timestamps is None else np.asarray(timestamps, dtype=np.float64)
        self._build()
        self._tls = threading.local()  # per-thread ray directions and ray buffers (render is thread-safe)
        self._mesh = None

    # ------------------------------------------------------------------ construction
    def _meshes(self, edge: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """All primitives as one mesh: vertices (V, 3), triangles (T, 3), slot (T,), part (T,)."""
        verts, tris, tri_slot, tri_part = [], [], [], []
        base = 0
        for i, prim in enumerate(self._prims):
            v, f, part = primitive_mesh(prim, edge)
            nf = len(prim.get("faces") or [prim["tex"]])
            local = _face_slot(prim["kind"], part) if nf > 1 else np.zeros(len(part), np.int64)
            verts.append(v)
            tris.append(f + base)
            tri_slot.append(self._first_slot[i] + local)
            tri_part.append(part)
            base += len(v)
        return (
            np.concatenate(verts),
            np.concatenate(tris).astype(np.int64),
            np.concatenate(tri_slot).astype(np.int64),
            np.concatenate(tri_part).astype(np.int8),
        )

    def _build(self) -> None:
        self._slots: list[tuple[int, dict]] = []  # (primitive index, texture)
        self._first_slot: list[int] = []
        self._prims = self.spec["primitives"]
        self._rot = [yaw_matrix(p.get("yaw", 0.0)) for p in self._prims]
        self._ctr = [np.asarray(p["center"], dtype=np.float64) for p in self._prims]
        axes = np.repeat(np.eye(3), 2, axis=0) * np.tile([-1.0, 1.0], 3)[:, None]  # part -> normal
        self._ctr32 = [c.astype(np.float32) for c in self._ctr]
        self._face_shade = [
            shading(((-axes if p["kind"] == "room" else axes) @ R.T).astype(np.float32))
            for p, R in zip(self._prims, self._rot)
        ]
        for i, prim in enumerate(self._prims):
            self._first_slot.append(len(self._slots))
            for tex in prim.get("faces") or [prim["tex"]]:
                self._slots.append((i, tex))
        self._tex = pack_textures([tex for _, tex in self._slots])
        self._geo = self._slot_geometry()
        # ray casting uses the coarse mesh (planar facets not subdivided): the same surface as the
        # fine ground-truth mesh, with far fewer triangles
        v, f, self.tri_slot, self.tri_part = self._meshes(RAYCAST_EDGE)
        self.vertices, self.triangles = v, f
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3c.Tensor(v.astype(np.float32))
        tm.triangle.indices = o3c.Tensor(f.astype(np.int32))
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(tm)

    def _slot_geometry(self) -> np.ndarray:
        """Per-slot primitive rows (S, _G_N) float64 for :func:`_surface` (layout at ``_G_KIND``)."""
        geo = np.zeros((len(self._slots), _G_N))
        for k, (pi, _) in enumerate(self._slots):
            prim, R = self._prims[pi], self._rot[pi]
            geo[k, _G_KIND] = _GEO_CODES[prim["kind"]]
            geo[k, _G_YAW] = prim.get("yaw", 0.0) != 0.0
            geo[k, _G_CTR : _G_CTR + 3] = self._ctr32[pi]
            geo[k, _G_RL : _G_RL + 9] = R.T.astype(np.float32).ravel()
            geo[k, _G_RW : _G_RW + 9] = R.astype(np.float32).ravel()
            geo[k, _G_RAD] = prim["size"][0] / 2
            geo[k, _G_SHADE : _G_SHADE + 6] = self._face_shade[pi]
        return geo

    @classmethod
    def from_dict(cls, d: dict, camera: PinholeCamera | None = None) -> Scene:
        from .trajectory import trajectory_from_dict

        traj = trajectory_from_dict(d["trajectory"]) if d.get("trajectory") else None
        return cls(d["scene"], traj, camera, d.get("timestamps"))

    # ------------------------------------------------------------------ queries
    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (N,) from world points (N, 3) to the nearest surface."""
        q = o3c.Tensor(np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3))
        return self._rc.compute_distance(q).numpy().astype(np.float64)

    def inside_objects(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """(N,) bool: inside (or within ``margin`` of) the bounding box of any non-room primitive."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        out = np.zeros(len(p), dtype=bool)
        for prim, R, c in zip(self._prims, self._rot, self._ctr):
            if prim["kind"] == "room":
                continue
            loc = (p - c) @ R
            out |= np.all(np.abs(loc) < np.asarray(prim["size"]) / 2 + margin, axis=1)
        return out

    def outside_room(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        W, D, H = self.room
        return (
            (np.abs(p[:, 0]) > W / 2 - margin)
            | (np.abs(p[:, 1]) > D / 2 - margin)
            | (p[:, 2] < margin)
            | (p[:, 2] > H - margin)
        )

    def surface_colour(self, points: np.ndarray, tri_ids: np.ndarray) -> np.ndarray:
        """Shaded colour (N, 3) float32 of world points (N, 3) lying on ray-casting triangles
        ``tri_ids`` (N,) (as returned by :meth:`cast`)."""
        tri_ids = np.asarray(tri_ids, dtype=np.int64)
        return self._colour(points, self.tri_slot[tri_ids], self.tri_part[tri_ids])

    def _colour(self, points: np.ndarray, slot: np.ndarray, part: np.ndarray) -> np.ndarray:
        """Shaded colour (N, 3) float32 of world points (N, 3) on texture slots and parts (N,)."""
        points = np.ascontiguousarray(points, dtype=np.float32).reshape(-1, 3)
        out = np.empty((len(points), 3), dtype=np.float32)
        slot = np.asarray(slot, np.int64)
        _colour_points(points, slot, np.asarray(part, np.int64), self._geo, self._tex, out)
        return out

    def _colour_numpy(self, points: np.ndarray, slot: np.ndarray, part: np.ndarray) -> np.ndarray:
        """:meth:`_colour` in NumPy with :func:`.textures.albedo` (the readable reference; slower)."""
        points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
        n = len(points)
        out = np.empty((n, 3), dtype=np.float32)
        if n == 0:
            return out
        order = np.argsort(slot.astype(np.int32), kind="stable")  # radix sort: groups by slot
        counts = np.bincount(slot, minlength=len(self._slots))
        ends = np.cumsum(counts)
        ps = points[order]
        parts = part[order]
        cs = np.empty((n, 3), dtype=np.float32)
        for k in np.nonzero(counts)[0]:
            sl = slice(ends[k] - counts[k], ends[k])
            pi, tex = self._slots[k]
            prim = self._prims[pi]
            R, c = self._rot[pi], self._ctr32[pi]
            loc = ps[sl] - c
            if prim.get("yaw", 0.0) != 0.0:
                loc = rotate(loc, R.T)
            pt = parts[sl]
            s, t, n_loc = _face_coords(prim["kind"], prim["size"], loc, pt)
            if prim["kind"] in ("box", "room"):  # flat faces: one shading value per face
                sh = self._face_shade[pi][pt]
            else:
                sh = shading(rotate(n_loc, R))
            cs[sl] = albedo(tex, s, t) * sh[:, None]
        out[order] = cs
        return np.clip(out, 0.0, 1.0, out=out)

    def pose_at(self, t):
        """Camera-to-world (4, 4) at time t (s), or (N, 4, 4) for an array of times."""
        if self.trajectory is None:
            raise ValueError("this scene has no trajectory")
        return self.trajectory.pose_at(t)

    # ------------------------------------------------------------------ rendering
    def _thread_cache(self) -> dict:
        """This thread's cache of ray directions and buffers (renders run in several threads)."""
        cache = getattr(self._tls, "cache", None)
        if cache is None:
            cache = self._tls.cache = {}
        return cache

    def _dirs(self, cam: PinholeCamera, k: int) -> tuple[np.ndarray, bool, np.ndarray]:
        key = (cam, k)
        cache = self._thread_cache()
        hit = cache.get(key)
        if hit is not None:
            return hit
        off = (np.arange(k) + 0.5) / k - 0.5
        v, u = np.meshgrid(
            np.arange(cam.height, dtype=np.float64), np.arange(cam.width, dtype=np.float64), indexing="ij"
        )
        us, vs = [], []
        for dv in off:
            for du in off:
                us.append(u + du)
                vs.append(v + dv)
        extra_centre = k % 2 == 0
        if extra_centre:
            us.append(u)
            vs.append(v)
        uu = np.stack(us).reshape(-1)
        vv = np.stack(vs).reshape(-1)
        d = np.stack([(uu - cam.cx) / cam.fx, (vv - cam.cy) / cam.fy, np.ones_like(uu)], 1)
        d = np.ascontiguousarray(d, dtype=np.float32)
        out = (d, extra_centre, np.empty((len(d), 6), dtype=np.float32))
        if len(cache) > 8:
            cache.clear()
        cache[key] = out
        return out

    def _chunks(self, cam: PinholeCamera, k: int) -> list:
        """The pixel ranges a render is split into, each with its own ray directions and buffer:
        [(p0, p1, dirs (R, 3) float32, buf (R, 6) float32, extra)], R = (k^2 + extra) * (p1 - p0),
        ray j * (p1 - p0) + i = sub-pixel ray j of pixel p0 + i; ``extra``: a last block of
        pixel-centre rays for the depth (even k). Cached per thread and camera."""
        key = ("chunks", cam, k)
        cache = self._thread_cache()
        hit = cache.get(key)
        if hit is not None:
            return hit
        d_all, extra, _ = self._dirs(cam, k)
        hw = cam.height * cam.width
        n_rays = len(d_all) // hw
        n = COLOUR_THREADS * CHUNKS_PER_THREAD if hw * k * k >= 20000 else 1
        edges = np.linspace(0, cam.height, n + 1).round().astype(int) * cam.width  # whole rows
        blocks = d_all.reshape(n_rays, hw, 3)
        out = []
        for p0, p1 in zip(edges[:-1], edges[1:]):
            d = np.ascontiguousarray(blocks[:, p0:p1].reshape(-1, 3))
            out.append((int(p0), int(p1), d, np.empty((len(d), 6), dtype=np.float32), extra))
        if len(cache) > 8:
            cache.clear()
        cache[key] = out
        return out

    def cast(
        self, c2w: np.ndarray, dirs_cam: np.ndarray, buf: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays with camera-frame directions (N, 3) float32 from pose c2w (4, 4).
        Returns t (N,) float32 (inf on a miss), triangle ids (N,) int64 (-1 on a miss) and the
        world directions (N, 3). ``buf`` (N, 6) float32 is reused for the rays if given."""
        dirs_cam = np.ascontiguousarray(dirs_cam, dtype=np.float32).reshape(-1, 3)
        if buf is None:
            buf = np.empty((len(dirs_cam), 6), dtype=np.float32)
        t, prim = self._cast_raw(c2w, dirs_cam, buf)
        ids = prim.astype(np.int64)
        miss = ~np.isfinite(t)
        if miss.any():
            ids[miss] = -1
        return t, ids, buf[:, 3:]

    def _cast_raw(
        self, c2w: np.ndarray, dirs_cam: np.ndarray, buf: np.ndarray, nthreads: int = 0
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`cast` without the id conversion: t (N,) float32 (inf on a miss) and Open3D's
        triangle ids (N,) uint32 (meaningless on a miss); the rays are left in ``buf`` (N, 6)."""
        c2w = np.asarray(c2w, dtype=np.float64)
        _fill_rays(dirs_cam, c2w[:3, :3].astype(np.float32), c2w[:3, 3].astype(np.float32), buf)
        ans = self._rc.cast_rays(o3c.Tensor.from_numpy(buf), nthreads=nthreads)
        return ans["t_hit"].numpy(), ans["primitive_ids"].numpy()

    def render(
        self, c2w: np.ndarray, camera: PinholeCamera | None = None, supersample: int = 2
    ) -> tuple[np.ndarray, np.ndarray]:
        """Render at camera-to-world ``c2w`` (4, 4) (OpenCV). Returns rgb (H, W, 3) float32 in [0, 1]
        (mean of ``supersample``^2 rays per pixel on a regular sub-pixel grid) and depth (H, W)
        float32 metres (z-depth of the ray through the pixel centre; 0 where nothing is hit)."""
        cam = camera or self.camera
        if cam is None:
            raise ValueError("render() needs a camera (this scene has none)")
        k = max(1, int(supersample))
        kk = k * k
        c2w = np.asarray(c2w, dtype=np.float64)
        R = c2w[:3, :3].astype(np.float32)
        o = c2w[:3, 3].astype(np.float32)
        hw = cam.height * cam.width
        rgb = np.empty((hw, 3), dtype=np.float32)
        depth = np.empty(hw, dtype=np.float32)
        chunks = self._chunks(cam, k)
        cast_threads = CAST_THREADS if len(chunks) > 1 else 0
        mid = kk // 2

        def work(chunk) -> None:
            p0, p1, dirs, buf, extra = chunk
            m = p1 - p0
            _fill_rays(dirs, R, o, buf)
            ans = self._rc.cast_rays(o3c.Tensor.from_numpy(buf), nthreads=cast_threads)
            t = ans["t_hit"].numpy()
            prim = ans["primitive_ids"].numpy()
            tc = t[kk * m :] if extra else t[mid * m : (mid + 1) * m]
            depth[p0:p1] = np.where(np.isfinite(tc), tc, 0.0)
            _colour_pixels(o, t, buf, prim, kk, m, 0, m, self.tri_slot, self.tri_part, self._geo, self._tex,
                           rgb[p0:p1])

        if len(chunks) == 1:
            work(chunks[0])
        else:  # the kernels release the GIL, so one band colours while another is cast
            for f in [_pool().submit(work, c) for c in chunks]:
                f.result()
        return rgb.reshape(cam.height, cam.width, 3), depth.reshape(cam.height, cam.width)

    # ------------------------------------------------------------------ ground-truth mesh
    @property
    def mesh(self) -> o3d.geometry.TriangleMesh:
        """The ground-truth mesh (legacy Open3D): planar faces as ~8 cm grids, vertex colours =
        shaded albedo. The same surface as the one rendered."""
        if self._mesh is None:
            v, f, slot, part = self._meshes(MESH_EDGE)
            owner = np.zeros(len(v), dtype=np.int64)
            flat_v = f.reshape(-1)
            flat_t = np.repeat(np.arange(len(f)), 3)
            owner[flat_v[::-1]] = flat_t[::-1]  # a triangle referencing each vertex
            colours = self._colour(v, slot[owner], part[owner])
            m = o3d.geometry.TriangleMesh(
                o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f.astype(np.int32))
            )
            m.vertex_colors = o3d.utility.Vector3dVector(colours)
            m.compute_vertex_normals()
            self._mesh = m
        return self._mesh

    def write_mesh(self, path: str | Path) -> None:
        if not o3d.io.write_triangle_mesh(
            str(path), self.mesh, write_ascii=False, compressed=False, print_progress=False
        ):
            raise OSError(f"{path}: cannot write mesh")

    def part_meshes(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per-primitive (vertices, triangles) in world coordinates (each one watertight)."""
        return [primitive_mesh(p, MESH_EDGE)[:2] for p in self._prims]
