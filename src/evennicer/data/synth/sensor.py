"""Sensor models applied to the ideal renders of :mod:`.scene`: Kinect v1 depth and motion blur.

Kinect v1 (structured light), :func:`kinect_depth`, on the z-depth of the ray through each pixel
centre, in this order:

1. projector shadow (:func:`projector_shadow`): the IR projector sits ``KINECT_BASELINE`` to the
   right (+x, the image's +u) of the depth camera, rows are rectified, so a pixel is seen by the
   projector at column ``u - b f / z``; a pixel that a nearer pixel to its right covers there (a
   running minimum from the right) gets no pattern and no depth. This leaves the band of about
   ``b f (1/z_near - 1/z_far)`` pixels on the left (far) side of a foreground edge, and nothing on
   its right; surfaces turned away from the projector drop out the same way. Computed on the clean
   depth (it is geometry, not noise).
2. lateral noise, at depth discontinuities only (:func:`lateral_jitter`): Nguyen et al. measure
   sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) px on edges; a pixel next to a jump larger than
   ``EDGE_JUMP`` of its depth takes the depth (and incidence) of the pixel at a rounded N(0,
   sigma_L) offset. Smooth surfaces are left alone: there the measured axial model below already
   holds the effect of a lateral error (a pixel moved along a slanted plane reads another depth).
3. missing depth: outside ``[Z_MIN, Z_MAX]`` metres, incidence above ``MAX_INCIDENCE_DEG``
   (the angle between the ray and the surface normal), and the shadow of step 1.
4. axial noise (:func:`axial_sigma`), Gaussian with Nguyen, Izadi & Lovell, "Modeling Kinect
   Sensor Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012, eq. for sigma_z::

       sigma_z(z, theta) = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2

   metres, z in metres, theta in radians.
5. disparity quantisation (:func:`quantise_depth`), after Khoshelham & Elberink, "Accuracy and
   Resolution of Kinect Depth Data for Indoor Mapping Applications", Sensors 12(2), 2012: the
   sensor measures disparity ``d = b f / z`` (baseline ``b`` = 0.075 m, focal ``f`` = 580 px of
   its own 640 px IR camera) in steps of 1/8 px, so the depth it reports is ``b f / d`` with ``d``
   rounded: steps of ``z^2 / (8 b f)``, 3 mm at 1 m, 46 mm at 4 m. These are the real sensor's
   steps whatever the rendered size (``SENSOR_BF``): a smaller image stands for a real Kinect's
   depth resized, not for a coarser sensor. The shadow of step 1 is geometry in the rendered
   image, so it uses the rendered focal (:func:`baseline_focal`).

Everything is a pure function of its arguments; randomness comes from the ``rng`` passed in
(:func:`frame_rng`: one stream per dataset seed and frame index, so frames do not depend on the
order they are rendered in). :func:`incidence_cos` is the one helper that needs a scene (a cast of
the pixel-centre rays for the triangle ids).

Motion blur, :func:`render_blurred`: the mean, in the rendered linear [0, 1] RGB, of renders at
``BLUR_SUBFRAMES`` poses at the centres of equal sub-intervals of the exposure
(:func:`subframe_times`); the count is odd, so the middle one is at the frame's own time and its
depth is the frame's depth.
"""

from __future__ import annotations

import numpy as np

from ...geometry import PinholeCamera

SENSORS = ("ideal", "kinect")

# Kinect v1 (Khoshelham & Elberink 2012; Nguyen et al. 2012)
KINECT_BASELINE = 0.075  # m, IR projector to IR camera; the projector is at +x of the camera
KINECT_FOCAL = 580.0  # px, focal of the sensor's own 640 x 480 IR camera
SENSOR_BF = KINECT_BASELINE * KINECT_FOCAL  # m px: disparity d = SENSOR_BF / z, quantised
DISPARITY_STEP = 1.0 / 8.0  # px, disparity resolution
Z_MIN, Z_MAX = 0.5, 4.5  # m, depth outside is missing (0)
MAX_INCIDENCE_DEG = 75.0  # beyond this angle between ray and normal the depth is missing
LATERAL_SIGMA_PX = 0.8  # Nguyen et al.: sigma_L = 0.8 + 0.035 theta / (pi/2 - theta) px
LATERAL_THETA_PX = 0.035
EDGE_JUMP = 0.05  # a 4-neighbour more than 5 % nearer or farther makes a pixel an edge

# motion blur
BLUR_SUBFRAMES = 9  # renders per blurred frame (odd: the middle one is at the frame's time)

_STREAM = 0x4B1E  # keeps the sensor's random stream apart from other users of the dataset seed


def frame_rng(seed: int, frame: int) -> np.random.Generator:
    """The sensor noise generator of frame ``frame`` of a dataset generated with ``seed``."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), int(frame), _STREAM]))


def baseline_focal(camera: PinholeCamera) -> float:
    """b f in metres x pixels of the rendered image: the projector's parallax in ``camera``'s
    pixels (the shadow geometry)."""
    return KINECT_BASELINE * float(camera.fx)


def axial_sigma(z: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Nguyen et al. (2012) axial standard deviation (same shape as z) in metres of depth z (m)
    seen at incidence theta (radians, < pi/2)."""
    z = np.asarray(z, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    g = np.maximum(np.pi / 2 - theta, 1e-6)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2 + 0.0001 / np.sqrt(np.maximum(z, 1e-6)) * theta**2 / g**2


def lateral_sigma(theta: np.ndarray, base_px: float = LATERAL_SIGMA_PX) -> np.ndarray:
    """Nguyen et al. (2012) lateral standard deviation in pixels at incidence theta (radians)."""
    theta = np.asarray(theta, dtype=np.float64)
    return base_px + LATERAL_THETA_PX * theta / np.maximum(np.pi / 2 - theta, 1e-6)


def quantise_depth(z: np.ndarray, bf: float) -> np.ndarray:
    """Depth (same shape, float64) that a disparity sensor reports for z (m, > 0): ``bf / d`` with
    the disparity ``d = bf / z`` rounded to ``DISPARITY_STEP`` px (at least one step)."""
    k = np.maximum(np.round(bf / np.asarray(z, dtype=np.float64) / DISPARITY_STEP), 1.0)
    return bf / (k * DISPARITY_STEP)


def projector_shadow(depth: np.ndarray, bf: float) -> np.ndarray:
    """(H, W) bool: pixels of depth (H, W) (m, 0 = miss) that the projector at ``+x`` cannot light.

    The projector sees pixel (u, z) at column ``p = u - bf / z``; scanning each row from the right,
    a pixel is in shadow when a pixel to its right reaches a projector column at or below its own
    less half a pixel (the occluder's half-pixel extent), i.e. when the projector ray to it passes
    through nearer geometry. Misses occlude nothing."""
    z = np.asarray(depth, dtype=np.float64)
    u = np.arange(z.shape[1], dtype=np.float64)
    with np.errstate(divide="ignore"):
        p = np.where(z > 0, u - bf / np.where(z > 0, z, 1.0), np.inf)
    # m[:, u] = min over u' > u of p[:, u'] - 0.5
    run = np.minimum.accumulate(p[:, ::-1], axis=1)[:, ::-1]
    m = np.full_like(p, np.inf)
    m[:, :-1] = run[:, 1:] - 0.5
    return (z > 0) & (p > m)


def edge_mask(depth: np.ndarray, jump: float = EDGE_JUMP) -> np.ndarray:
    """(H, W) bool: pixels whose depth differs from a 4-neighbour's by more than ``jump`` of the
    nearer one, or that border a miss (depth 0)."""
    z = np.asarray(depth, dtype=np.float64)

    def jumps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        return np.where(lo > 0, hi - lo > jump * lo, hi > 0)

    out = np.zeros(z.shape, dtype=bool)
    e = jumps(z[:, 1:], z[:, :-1])  # left-right pairs
    out[:, 1:] |= e
    out[:, :-1] |= e
    e = jumps(z[1:, :], z[:-1, :])  # up-down pairs
    out[1:, :] |= e
    out[:-1, :] |= e
    return out


def lateral_jitter(
    depth: np.ndarray, normal_cos: np.ndarray, rng: np.random.Generator, base_px: float = LATERAL_SIGMA_PX
) -> tuple[np.ndarray, np.ndarray]:
    """Depth and incidence cosine (H, W) with each edge pixel (:func:`edge_mask`) replaced by the
    pixel at a rounded Gaussian offset (sigma :func:`lateral_sigma`, each axis, clamped to the
    image). Draws 2 H W normals from ``rng`` whatever the content."""
    z = np.asarray(depth, dtype=np.float64)
    c = np.asarray(normal_cos, dtype=np.float64)
    h, w = z.shape
    noise = rng.standard_normal((2, h, w))
    if base_px <= 0:
        return z, c
    sig = lateral_sigma(np.arccos(np.clip(c, 0.0, 1.0)), base_px)
    v, u = np.indices((h, w))
    vi = np.clip(v + np.round(noise[0] * sig).astype(np.int64), 0, h - 1)
    ui = np.clip(u + np.round(noise[1] * sig).astype(np.int64), 0, w - 1)
    edge = edge_mask(z)
    return np.where(edge, z[vi, ui], z), np.where(edge, c[vi, ui], c)


def kinect_depth(
    depth: np.ndarray,
    normal_cos: np.ndarray,
    camera: PinholeCamera,
    rng: np.random.Generator,
    *,
    lateral_px: float = LATERAL_SIGMA_PX,
) -> np.ndarray:
    """Kinect v1 depth (H, W) float32 metres (0 = missing) from the ideal z-depth (H, W) (m, 0 =
    miss) and the cosine (H, W) of the angle between each pixel's ray and the surface normal
    (:func:`incidence_cos`); ``camera`` gives the pixels the projector's shadow is measured in. Steps in the
    module docstring; ``lateral_px=0`` turns the lateral noise off. Draws 3 H W normals."""
    z = np.asarray(depth, dtype=np.float64)
    if z.shape != np.shape(normal_cos):
        raise ValueError(f"depth {z.shape} and normal_cos {np.shape(normal_cos)} differ in shape")
    bf = baseline_focal(camera)
    shadow = projector_shadow(z, bf)
    z, c = lateral_jitter(z, normal_cos, rng, lateral_px)
    theta = np.arccos(np.clip(c, 0.0, 1.0))
    valid = (z >= Z_MIN) & (z <= Z_MAX) & (theta <= np.radians(MAX_INCIDENCE_DEG)) & ~shadow
    noisy = z + axial_sigma(z, theta) * rng.standard_normal(z.shape)
    out = np.zeros(z.shape, dtype=np.float32)
    out[valid] = quantise_depth(noisy[valid], SENSOR_BF)
    return out


def pixel_rays(camera: PinholeCamera) -> np.ndarray:
    """Camera-frame directions (H W, 3) float32 of the pixel-centre rays, z = 1 (row-major)."""
    v, u = np.meshgrid(
        np.arange(camera.height, dtype=np.float64), np.arange(camera.width, dtype=np.float64), indexing="ij"
    )
    d = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)], -1)
    return np.ascontiguousarray(d.reshape(-1, 3), dtype=np.float32)


def triangle_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Unit normals (T, 3) of triangles (T, 3) indexing vertices (V, 3) (orientation arbitrary)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(triangles, dtype=np.int64)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def incidence_cos(
    scene, c2w: np.ndarray, camera: PinholeCamera, normals: np.ndarray | None = None
) -> np.ndarray:
    """|cos| (H, W) float64 of the angle between each pixel-centre ray from pose c2w (4, 4) and the
    normal of the triangle it hits in ``scene``'s ray-casting mesh (0 on a miss). ``normals``:
    :func:`triangle_normals` of ``scene.vertices, scene.triangles``, computed if not given."""
    if normals is None:
        normals = triangle_normals(scene.vertices, scene.triangles)
    _, ids, dirs = scene.cast(c2w, pixel_rays(camera))
    d = dirs.astype(np.float64)
    hit = ids >= 0
    n = normals[np.where(hit, ids, 0)]
    cos = np.abs((n * d).sum(1)) / np.linalg.norm(d, axis=1)
    return np.where(hit, cos, 0.0).reshape(camera.height, camera.width)


def subframe_times(t: float, exposure: float, n: int = BLUR_SUBFRAMES) -> np.ndarray:
    """(n,) times at the centres of n equal parts of the exposure [t - exposure/2, t + exposure/2]
    (for odd n the middle one is t itself)."""
    return float(t) + float(exposure) * ((np.arange(n) + 0.5) / n - 0.5)


def render_blurred(scene, poses: np.ndarray, camera: PinholeCamera, supersample: int = 2):
    """Motion-blurred frame over sub-frame poses (n, 4, 4): rgb (H, W, 3) float32 = the mean of the
    n renders' rgb (summed in float64, so n equal renders give that render's bits), and depth
    (H, W) float32 = the depth of the middle pose's render."""
    poses = np.asarray(poses, dtype=np.float64)
    acc = None
    depth = None
    for j, c2w in enumerate(poses):
        rgb, d = scene.render(c2w, camera, supersample=supersample)
        acc = rgb.astype(np.float64) if acc is None else acc + rgb
        if j == len(poses) // 2:
            depth = d
    return (acc / len(poses)).astype(np.float32), depth
