"""Levenberg-Marquardt on a camera pose, for least-squares tracker terms.

The pose is the initial guess moved by a 6-vector ξ = [ρ, ω] in the guess's camera frame,
rotation and translation decoupled (:func:`perturb`):

    R = R0 · exp(ω),   t = t0 + R0 · ρ.

``residual_fn(c2w (4, 4) float32) -> (N,)`` is any residual vector whose cost is Σ r²; it is
evaluated without autograd. The Jacobian J (N, P) is taken by forward differences (P more
evaluations per step: a renderer's forward pass is cheaper than its backward pass, and no
operation needs a forward-mode derivative). A step solves

    (JᵀWJ + Λ + μ · diag(JᵀWJ)) δ = −(JᵀWr + Λ ξ)

with Λ = diag(prior) a Gaussian prior pulling ξ back to 0 (the initial guess), W the robust
weights (Cauchy, :func:`cauchy_weights`, or 1) and μ the damping: a step that lowers the cost
is taken and μ shrinks, otherwise μ grows and the step is retried. P is 3 (rotation only, ρ = 0)
or 6.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from ..geometry import so3_exp


def perturb(init: torch.Tensor, xi: torch.Tensor) -> torch.Tensor:
    """init (4, 4), xi (6,) = [ρ, ω] -> (4, 4): R0 exp(ω), t0 + R0 ρ."""
    r0, t0 = init[:3, :3], init[:3, 3]
    out = init.clone()
    out[:3, :3] = r0 @ so3_exp(xi[3:])
    out[:3, 3] = t0 + r0 @ xi[:3]
    return out


def cauchy_weights(r: torch.Tensor, c: float | None) -> torch.Tensor:
    """(N,) IRLS weights of the Cauchy loss c²/2 ln(1 + (r/c)²): 1 / (1 + (r/c)²); all 1
    when c is None."""
    if c is None:
        return torch.ones_like(r)
    return 1.0 / (1.0 + (r / c) ** 2)


def robust_cost(r: torch.Tensor, c: float | None) -> torch.Tensor:
    """Σ r² (c None) or Σ c² ln(1 + (r/c)²) (twice the Cauchy loss, equal to Σ r² for small r)."""
    if c is None:
        return (r * r).sum()
    return (c * c * torch.log1p((r / c) ** 2)).sum()


@dataclass
class LMResult:
    """c2w (4, 4) float32 at the solution; xi (6,); cost at it (robust cost + prior) and at the
    start; evals: residual evaluations used; steps: steps taken."""

    c2w: torch.Tensor
    xi: torch.Tensor
    cost: float
    cost0: float
    evals: int
    steps: int


def lm_pose(residual_fn: Callable[[torch.Tensor], torch.Tensor], init: torch.Tensor,
            iters: int, rotation_only: bool = True, prior: tuple[float, float] = (0.0, 0.0),
            robust: float | None = None, fd_step: float = 1e-3, damping: float = 1e-3
            ) -> LMResult:
    """Minimise robust_cost(residual_fn(perturb(init, ξ))) + Σ Λ ξ² over ξ by LM.

    init (4, 4) float32; iters: Jacobian evaluations (each costs P + 1 residual evaluations, a
    rejected step one more); prior (translation, rotation) information per m² / rad²;
    robust: Cauchy scale c of the residuals (None = plain least squares); fd_step: forward
    difference step in m and rad."""
    dev = init.device
    idx = torch.arange(3, 6) if rotation_only else torch.arange(6)
    lam = torch.tensor([prior[0]] * 3 + [prior[1]] * 3, dtype=torch.float64)[idx]
    xi = torch.zeros(6, dtype=torch.float32, device=dev)

    def cost_of(r: torch.Tensor, x: torch.Tensor) -> float:
        return float(robust_cost(r.double(), robust)) + float((lam * x[idx].double().cpu() ** 2).sum())

    with torch.no_grad():
        r = residual_fn(perturb(init, xi))
        evals = 1
        cost = cost0 = cost_of(r, xi)
        mu = damping
        steps = 0
        for _ in range(iters):
            cols = []
            for j in idx.tolist():
                x = xi.clone()
                x[j] += fd_step
                cols.append((residual_fn(perturb(init, x)) - r) / fd_step)
            evals += len(cols)
            jac = torch.stack(cols, 1).double()  # (N, P)
            w = cauchy_weights(r.double(), robust)
            jw = jac * w[:, None]
            h = (jw.T @ jac).cpu()
            g = (jw.T @ r.double()).cpu() + lam * xi[idx].double().cpu()
            h_lam = h + torch.diag(lam)
            while True:
                a = h_lam + mu * torch.diag(torch.diag(h).clamp_min(1e-12))
                delta = -torch.linalg.solve(a, g)
                x = xi.clone()
                x[idx] += delta.to(torch.float32).to(dev)
                r_new = residual_fn(perturb(init, x))
                evals += 1
                c_new = cost_of(r_new, x)
                if c_new < cost:
                    xi, r, cost = x, r_new, c_new
                    mu = max(mu / 3.0, 1e-7)
                    steps += 1
                    break
                mu *= 4.0
                if mu > 1e4:
                    break
            if mu > 1e4:
                break
    return LMResult(perturb(init, xi), xi, cost, cost0, evals, steps)


__all__ = ["LMResult", "cauchy_weights", "lm_pose", "perturb", "robust_cost"]
