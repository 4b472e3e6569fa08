"""slam.solver: the LM pose solver on a problem with a known answer (pinhole projections of
fixed 3-D points), independent of the renderer."""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from evennicer.slam.solver import cauchy_weights, lm_pose, perturb, robust_cost


def _pose(rotvec, t) -> torch.Tensor:
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    m[:3, 3] = t
    return torch.tensor(m, dtype=torch.float32)


def _problem(true_c2w: torch.Tensor, n: int = 200, seed: int = 0):
    """Residuals: pixel offsets of n world points seen from c2w against their pixels at
    true_c2w (f = 300)."""
    g = np.random.default_rng(seed)
    cam_pts = np.c_[g.uniform(-1, 1, (n, 2)), g.uniform(1.5, 4, n)]
    world = (true_c2w[:3, :3].double().numpy() @ cam_pts.T).T + true_c2w[:3, 3].double().numpy()
    world = torch.tensor(world, dtype=torch.float32)

    def project(c2w: torch.Tensor) -> torch.Tensor:
        p = (world - c2w[:3, 3]) @ c2w[:3, :3]
        return 300.0 * p[:, :2] / p[:, 2:3]

    target = project(true_c2w)
    return (lambda c2w: (project(c2w) - target).reshape(-1)), target


def test_perturb_zero_is_identity_and_matches_its_definition():
    init = _pose([0.1, -0.2, 0.3], [1.0, 2.0, -0.5])
    assert torch.allclose(perturb(init, torch.zeros(6)), init)
    xi = torch.tensor([0.01, 0.02, -0.03, 0.05, -0.02, 0.01])
    out = perturb(init, xi).double().numpy()
    r0 = init[:3, :3].double().numpy()
    want_r = r0 @ Rotation.from_rotvec(xi[3:].numpy()).as_matrix()
    np.testing.assert_allclose(out[:3, :3], want_r, atol=1e-6)
    np.testing.assert_allclose(out[:3, 3], init[:3, 3].numpy() + r0 @ xi[:3].numpy(), atol=1e-6)


def test_lm_recovers_a_pose_from_a_wrong_guess():
    """From 4 degrees and 5 cm off, a few LM steps land on the true pose."""
    true = _pose([0.2, 0.1, -0.1], [0.3, -0.2, 0.1])
    init = perturb(true, torch.tensor([0.05, -0.03, 0.02, 0.05, -0.04, 0.03]))
    fn, _ = _problem(true)
    res = lm_pose(fn, init, iters=6, rotation_only=False)
    err = np.linalg.inv(res.c2w.double().numpy()) @ true.double().numpy()
    assert np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()) < 0.05
    assert np.linalg.norm(err[:3, 3]) < 2e-3
    assert res.cost < 1e-3 * res.cost0 and res.steps >= 1
    assert res.evals >= 1 + 6 * res.steps


def test_rotation_only_keeps_the_translation_and_fits_the_rotation():
    true = _pose([0.2, 0.1, -0.1], [0.3, -0.2, 0.1])
    init = perturb(true, torch.tensor([0.0, 0.0, 0.0, 0.04, 0.03, -0.02]))
    fn, _ = _problem(true)
    res = lm_pose(fn, init, iters=5, rotation_only=True)
    assert torch.equal(res.c2w[:3, 3], init[:3, 3]) and torch.all(res.xi[:3] == 0)
    err = res.c2w[:3, :3].double().numpy().T @ true[:3, :3].double().numpy()
    assert np.degrees(Rotation.from_matrix(err).magnitude()) < 0.05


def test_a_strong_prior_holds_the_guess():
    true = _pose([0.2, 0.1, -0.1], [0.3, -0.2, 0.1])
    init = perturb(true, torch.tensor([0.0, 0.0, 0.0, 0.04, 0.0, 0.0]))
    fn, _ = _problem(true)
    free = lm_pose(fn, init, iters=5)
    held = lm_pose(fn, init, iters=5, prior=(0.0, 1e9))
    assert float(free.xi[3]) < -0.035  # moved back by about the 0.04 rad offset
    assert abs(float(held.xi[3])) < 0.1 * abs(float(free.xi[3]))


def test_cauchy_resists_outliers_that_pull_least_squares_off():
    true = _pose([0.2, 0.1, -0.1], [0.3, -0.2, 0.1])
    init = perturb(true, torch.tensor([0.0, 0.0, 0.0, 0.03, -0.02, 0.01]))
    fn, target = _problem(true)
    bad = torch.zeros_like(target)
    bad[:30] = 80.0  # 15 % of the points 80 px off in both axes

    def fn_out(c2w):
        return fn(c2w) + bad.reshape(-1)

    def rot_err(c2w):
        e = c2w[:3, :3].double().numpy().T @ true[:3, :3].double().numpy()
        return np.degrees(Rotation.from_matrix(e).magnitude())

    ls = lm_pose(fn_out, init, iters=8)
    rob = lm_pose(fn_out, init, iters=8, robust=5.0)
    assert rot_err(rob.c2w) < 0.1 < rot_err(ls.c2w)


def test_robust_cost_and_weights():
    r = torch.tensor([0.0, 0.01, 3.0, -3.0])
    assert torch.equal(cauchy_weights(r, None), torch.ones(4))
    np.testing.assert_allclose(cauchy_weights(r, 3.0).numpy(), [1, 1 / (1 + 1e-4 / 9), 0.5, 0.5],
                               rtol=1e-6)
    assert float(robust_cost(r, None)) == float((r * r).sum())
    np.testing.assert_allclose(float(robust_cost(r, 3.0)), 9 * np.log1p(1e-4 / 9) + 18 * np.log(2),
                               rtol=1e-5)
    assert abs(float(robust_cost(torch.tensor([1e-3]), 1.0)) - 1e-6) < 1e-9
