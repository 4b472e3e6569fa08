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
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import open3d as o3d
import open3d.core as o3c

from ...geometry import PinholeCamera
from .shapes import PART_CYL_BOTTOM, PART_CYL_SIDE, PART_CYL_TOP, primitive_mesh, yaw_matrix
from .textures import albedo

COLOUR_THREADS = 2  # texturing of one render is split over this many threads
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
        # ray casting uses the coarse mesh (planar facets not subdivided): the same surface as the
        # fine ground-truth mesh, with far fewer triangles
        v, f, self.tri_slot, self.tri_part = self._meshes(RAYCAST_EDGE)
        self.vertices, self.triangles = v, f
        tm = o3d.t.geometry.TriangleMesh()
        tm.vertex.positions = o3c.Tensor(v.astype(np.float32))
        tm.triangle.indices = o3c.Tensor(f.astype(np.int32))
        self._rc = o3d.t.geometry.RaycastingScene()
        self._rc.add_triangles(tm)

    @classmethod
    def from_dict(cls, d: dict, camera: PinholeCamera | None = None) -> Scene:
        from .trajectory import Trajectory

        traj = Trajectory.from_dict(d["trajectory"]) if d.get("trajectory") else None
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
    def _dirs(self, cam: PinholeCamera, k: int) -> tuple[np.ndarray, bool, np.ndarray]:
        key = (cam, k)
        cache = getattr(self._tls, "cache", None)
        if cache is None:
            cache = self._tls.cache = {}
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

    def cast(
        self, c2w: np.ndarray, dirs_cam: np.ndarray, buf: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Cast rays with camera-frame directions (N, 3) float32 from pose c2w (4, 4).
        Returns t (N,) float32 (inf on a miss), triangle ids (N,) int64 (-1 on a miss) and the
        world directions (N, 3). ``buf`` (N, 6) float32 is reused for the rays if given."""
        c2w = np.asarray(c2w, dtype=np.float64)
        if buf is None:
            buf = np.empty((len(dirs_cam), 6), dtype=np.float32)
        cols = dirs_cam.T  # (3, N) views; columns of buf written one by one (no BLAS, no temporaries)
        R = c2w[:3, :3].astype(np.float32)
        tmp = np.empty(len(dirs_cam), dtype=np.float32)
        for i in range(3):
            np.multiply(cols[0], R[i, 0], out=tmp)
            tmp += cols[1] * R[i, 1]
            tmp += cols[2] * R[i, 2]
            buf[:, 3 + i] = tmp
        buf[:, :3] = c2w[:3, 3].astype(np.float32)
        ans = self._rc.cast_rays(o3c.Tensor.from_numpy(buf))
        t = ans["t_hit"].numpy()
        ids = ans["primitive_ids"].numpy().astype(np.int64)
        miss = ~np.isfinite(t)
        if miss.any():
            ids[miss] = -1
        return t, ids, buf[:, 3:]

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
        dirs, extra, buf = self._dirs(cam, k)
        c2w = np.asarray(c2w, dtype=np.float64)
        t, ids, d_w = self.cast(c2w, dirs, buf)
        hw = cam.height * cam.width
        n_sub = k * k * hw
        if extra:
            tc = t[n_sub:]
        else:
            mid = (k * k) // 2
            tc = t[mid * hw : (mid + 1) * hw]
        depth = np.where(np.isfinite(tc), tc, 0.0).astype(np.float32).reshape(cam.height, cam.width)
        ts, ids_s = t[:n_sub], ids[:n_sub]
        o = c2w[:3, 3]
        col = np.zeros((n_sub, 3), dtype=np.float32)
        ok = ids_s >= 0
        hit = None if ok.all() else np.nonzero(ok)[0]  # None: every ray hit (a closed room)
        self._colour_parallel(o.astype(np.float32), ts, d_w, ids_s, hit, col)
        rgb = col.reshape(k * k, hw, 3).mean(0).reshape(cam.height, cam.width, 3).astype(np.float32)
        return rgb, depth

    def _colour_parallel(self, o, ts, d_w, ids, hit, col) -> None:
        """col[hit] = colour of the hits (``hit`` None: all rays, n = len(col)); split over
        COLOUR_THREADS threads (NumPy releases the GIL)."""
        n = len(col) if hit is None else len(hit)
        n_chunks = COLOUR_THREADS if n >= 20000 else 1

        def work(sel) -> None:
            col[sel] = self.surface_colour(o + ts[sel, None] * d_w[sel], ids[sel])

        if hit is None:  # contiguous slices: views, no gathers
            edges = np.linspace(0, n, n_chunks + 1).round().astype(int)
            chunks = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
        else:
            chunks = np.array_split(hit, n_chunks)
        if n_chunks == 1:
            work(chunks[0])
            return
        for f in [_pool().submit(work, c) for c in chunks]:
            f.result()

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
