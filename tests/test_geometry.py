import numpy as np
import torch
from scipy.spatial.transform import Rotation

from evennicer.geometry import (
    PinholeCamera,
    c2w_to_tensor,
    camera_rays,
    const_speed_guess,
    inv_se3,
    opencv_to_opengl,
    project,
    quat_to_rotmat,
    se3_exp,
    tensor_to_c2w,
    warp_depth,
)


def random_pose(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng.integers(1 << 30)).as_matrix()
    T[:3, 3] = rng.normal(size=3)
    return T


def test_quaternion_round_trip_and_nonunit():
    rng = np.random.default_rng(0)
    for _ in range(5):
        T = torch.tensor(random_pose(rng))
        t = c2w_to_tensor(T)
        assert torch.allclose(tensor_to_c2w(t), T, atol=1e-10)
        t2 = t.clone()
        t2[:4] *= 3.0  # non-unit quaternion: implicitly normalised
        assert torch.allclose(tensor_to_c2w(t2), T, atol=1e-10)


def test_quat_matches_scipy():
    q = np.array([0.3, -0.2, 0.5, 0.7])
    q /= np.linalg.norm(q)
    R = quat_to_rotmat(torch.tensor(q)).numpy()
    ref = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
    assert np.allclose(R, ref)


def test_se3_exp_small_and_large():
    xi = torch.tensor([0.1, -0.2, 0.3, 0.0, 0.0, 0.0], dtype=torch.float64)
    T = se3_exp(xi)
    assert torch.allclose(T[:3, 3], xi[:3])
    assert torch.allclose(T[:3, :3], torch.eye(3, dtype=torch.float64))
    w = torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64)
    T = se3_exp(torch.cat([torch.zeros(3, dtype=torch.float64), w]))
    assert torch.allclose(T[:3, :3], torch.tensor(Rotation.from_rotvec(w.numpy()).as_matrix()), atol=1e-12)
    # gradient finite at zero
    xi0 = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    se3_exp(xi0).sum().backward()
    assert torch.isfinite(xi0.grad).all()


def test_const_speed_exact_on_constant_velocity():
    rng = np.random.default_rng(1)
    step = random_pose(rng)
    step[:3, 3] *= 0.05
    P0 = random_pose(rng)
    P1 = step @ P0
    P2 = step @ P1
    assert np.allclose(const_speed_guess(P1, P0), P2)
    assert np.allclose(inv_se3(P0) @ P0, np.eye(4))


def test_const_speed_chain_stays_rigid():
    """Extrapolating from extrapolated poses (NICE-SLAM between RGB-D frames) must stay a rigid
    motion: without re-orthonormalisation the rounding error doubles every frame and the
    rotation degenerates (det 0.03 after 40 frames in a tau = 5 run)."""
    rng = np.random.default_rng(3)
    step = random_pose(rng)
    step[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.02).as_matrix()
    step[:3, 3] = rng.normal(size=3) * 0.02
    poses = [random_pose(rng)]
    poses.append(step @ poses[0])
    for _ in range(200):
        poses.append(const_speed_guess(poses[-1], poses[-2]))
    expect = np.linalg.matrix_power(step, 201) @ poses[0]
    r = poses[-1][:3, :3]
    assert np.allclose(r @ r.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(r), 1.0)
    np.testing.assert_allclose(poses[-1], expect, atol=1e-6)


def test_opengl_conversion_involutive():
    T = random_pose(np.random.default_rng(2))
    assert np.allclose(opencv_to_opengl(opencv_to_opengl(T)), T)


def test_rays_match_projection():
    cam = PinholeCamera(48, 64, 50.0, 52.0, 31.5, 23.5)
    rng = np.random.default_rng(3)
    c2w = random_pose(rng)
    u = torch.tensor([0.0, 10.0, 63.0, 31.5])
    v = torch.tensor([0.0, 40.0, 47.0, 23.5])
    o, d = camera_rays(cam, torch.tensor(c2w), u, v)
    depth = torch.tensor([1.0, 2.0, 0.5, 3.0], dtype=torch.float64)
    pts = (o + d * depth[:, None]).numpy()
    uv, z = project(cam, inv_se3(c2w), pts)
    assert np.allclose(uv[:, 0], u.numpy()) and np.allclose(uv[:, 1], v.numpy())
    assert np.allclose(z, depth.numpy())


def test_warp_depth_plane_translation_and_occlusion():
    """A wall at 2 m seen from 0.5 m closer reads 1.5 m everywhere (the splatting gaps of the
    magnified view filled), from 0.5 m further 2.5 m with a border the source never saw (0);
    the identity warp keeps the map; of two surfaces landing on one pixel the nearer wins."""
    cam = PinholeCamera(48, 64, 50.0, 50.0, 31.5, 23.5)
    wall = np.full((48, 64), 2.0)
    assert np.allclose(warp_depth(cam, wall, np.eye(4), np.eye(4)), wall)
    fwd = np.eye(4)
    fwd[2, 3] = 0.5
    assert np.allclose(warp_depth(cam, wall, np.eye(4), fwd), 1.5)
    d = warp_depth(cam, wall, np.eye(4), np.linalg.inv(fwd))
    seen = d > 0
    assert np.allclose(d[seen], 2.5) and seen[10:38, 10:54].all() and not seen[0, 0]
    box = wall.copy()
    box[20:28, 28:36] = 1.0  # a near patch in front of the wall
    side = np.eye(4)
    side[0, 3] = 0.1  # 0.1 m to the right: the patch moves left over the wall (2.5 px more)
    d2 = warp_depth(cam, box, np.eye(4), side)
    assert np.isclose(d2[24, 28], 1.0) and np.isclose(d2[24, 2], 2.0)
    assert d2.min() == 0.0 and d2.max() == 2.0


# ------------------------------------------------------------ direct tests of pure functions


def test_so3_exp_matches_scipy_rotvec_including_tiny_and_large_angles():
    from evennicer.geometry import so3_exp

    rng = np.random.default_rng(3)
    axes = rng.normal(size=(6, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.array([0.0, 1e-7, 1e-3, 0.5, 2.0, np.pi - 1e-3])
    w = axes * angles[:, None]
    got = so3_exp(torch.from_numpy(w)).numpy()
    want = Rotation.from_rotvec(w).as_matrix()
    np.testing.assert_allclose(got, want, atol=1e-12)
    # rotation matrices, and batched over leading dimensions
    eye = np.broadcast_to(np.eye(3), got.shape)
    np.testing.assert_allclose(got @ np.swapaxes(got, -1, -2), eye, atol=1e-12)
    assert so3_exp(torch.zeros(2, 4, 3, dtype=torch.float64)).shape == (2, 4, 3, 3)


def _pose(yaw_deg: float, t) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = t
    return T


def test_interpolate_poses_hand_computed_slerp_lerp_and_clamping():
    from evennicer.geometry import interpolate_poses

    times = np.array([0.0, 2.0, 3.0])
    poses = np.stack([_pose(0, [0, 0, 0]), _pose(90, [2, 0, 0]), _pose(90, [2, 1, 0])])
    out = interpolate_poses(times, poses, np.array([-1.0, 0.0, 0.5, 1.0, 2.0, 2.5, 9.0]))
    want = [_pose(0, [0, 0, 0]),        # before the first time: clamped
            _pose(0, [0, 0, 0]),
            _pose(22.5, [0.5, 0, 0]),   # a quarter of the way: a quarter of the 90-degree turn
            _pose(45, [1, 0, 0]),
            _pose(90, [2, 0, 0]),       # at a knot: the knot
            _pose(90, [2, 0.5, 0]),     # no rotation between the last two: translation only
            _pose(90, [2, 1, 0])]       # after the last time: clamped
    np.testing.assert_allclose(out, np.stack(want), atol=1e-12)


def test_scaled_size_is_int_of_the_product_and_at_least_one():
    from evennicer.geometry import scaled_size

    assert scaled_size(680, 1200, 0.15) == (102, 180)
    assert scaled_size(90, 160, 0.3) == (27, 48)
    assert scaled_size(90, 160, 1.0) == (90, 160)
    assert scaled_size(4, 4, 0.1) == (1, 1)
