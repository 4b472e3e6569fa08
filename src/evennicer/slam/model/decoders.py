"""NICE-SLAM decoders: middle / fine occupancy MLPs, colour MLP, optional coarse.

Module and parameter names follow NICE-SLAM's ``MLP`` (``embedder._B``, ``pts_linears.i``,
``fc_c.i``, ``output_linear``) so its published ``middle_fine.pt`` / ``coarse.pt`` load directly
(:func:`load_nice_checkpoint`).

Implementation note: the five feature projections ``fc_c[i](c)`` are evaluated as one matmul
against the concatenated weights (mathematically identical; fewer small kernels).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...config.schema import DecodersConfig
from ...errors import DataError

SKIPS = (2,)


def dense(in_dim: int, out_dim: int, activation: str = "relu",
          generator: torch.Generator | None = None) -> nn.Linear:
    """NICE-SLAM's DenseLayer: Linear with Xavier-uniform weights (gain of the activation), zero bias."""
    lin = nn.utils.skip_init(nn.Linear, in_dim, out_dim)
    nn.init.xavier_uniform_(lin.weight, gain=nn.init.calculate_gain(activation), generator=generator)
    nn.init.zeros_(lin.bias)
    return lin


def linear(in_dim: int, out_dim: int, generator: torch.Generator | None = None) -> nn.Linear:
    """``nn.Linear`` with PyTorch's default init (U(+-1/sqrt(fan_in)) for weight and bias),
    drawn from ``generator`` instead of the global RNG."""
    lin = nn.utils.skip_init(nn.Linear, in_dim, out_dim)
    k = 1.0 / in_dim ** 0.5
    nn.init.uniform_(lin.weight, -k, k, generator=generator)
    nn.init.uniform_(lin.bias, -k, k, generator=generator)
    return lin


class FourierEmbedding(nn.Module):
    """gamma(p) = sin(p @ B), B (3, dim) ~ N(0, 1) * scale, learnable. p in world metres."""

    def __init__(self, dim: int = 93, scale: float = 25.0, generator: torch.Generator | None = None):
        super().__init__()
        self._B = nn.Parameter(torch.randn((3, dim), generator=generator) * scale)

    @property
    def out_dim(self) -> int:
        return self._B.shape[1]

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return torch.sin(p @ self._B)


class MLP(nn.Module):
    """NICE-SLAM ``MLP``: h = gamma(p); for i: h = relu(L_i(h)) + fc_c[i](c); skip concat at 2.

    forward(p (N, 3) world, c (N, c_dim)) -> (N, out_dim), no output activation.
    """

    def __init__(self, c_dim: int, out_dim: int, cfg: DecodersConfig,
                 generator: torch.Generator | None = None):
        super().__init__()
        hidden, n_blocks = cfg.hidden, cfg.n_blocks
        self.embedder = FourierEmbedding(cfg.fourier_dim, cfg.fourier_scale, generator)
        emb = self.embedder.out_dim
        self.c_dim = c_dim
        self.n_blocks = n_blocks
        self.fc_c = nn.ModuleList([linear(c_dim, hidden, generator) for _ in range(n_blocks)])
        self.pts_linears = nn.ModuleList(
            [dense(emb, hidden, generator=generator)]
            + [dense(hidden + emb if i in SKIPS else hidden, hidden, generator=generator)
               for i in range(n_blocks - 1)])
        self.output_linear = dense(hidden, out_dim, "linear", generator)

    def forward(self, p: torch.Tensor, c: torch.Tensor | tuple[torch.Tensor, ...],
                emb: torch.Tensor | None = None) -> torch.Tensor:
        """p (N, 3) world, c (N, c_dim) or a tuple of parts whose concatenation is the feature
        (the fine decoder's [fine, middle]: each part meets its slice of the weights), emb:
        precomputed gamma(p).

        The same function as NICE-SLAM's loop, fused: each block's feature term is accumulated
        into the relu output by one ``addmm`` per part, and its bias ``fc_c[i].bias`` is carried
        into the next layer's bias (W (h + b_c) + b = W h + (W b_c + b)); the skip layer's
        ``[gamma(p), h]`` is never concatenated. No separate (N, hidden) additions, no strided
        views of one wide matmul (docs/design.md). The relu runs in place on
        the matmul's output (whose backward does not need it); without autograd (the tracker's
        pruning pass) the accumulations run in place too, which skips a copy of (N, hidden) per
        term and gives the same bits. The weights come from :meth:`plan`."""
        e = self.embedder(p) if emb is None else emb
        parts = c if isinstance(c, tuple) else (c,)
        widths = tuple(part.shape[-1] for part in parts)
        plan = self._plan.get(widths) if self._plan is not None else None
        if plan is None:
            plan = self.plan(widths)
            if self._plan is not None:
                self._plan[widths] = plan
        inplace = not torch.is_grad_enabled() and not torch.is_autocast_enabled(e.device.type)
        acc = torch.Tensor.addmm_ if inplace else torch.addmm  # addmm_ has no autocast
        h = e
        for bias, wt, wet, wcts in plan[:-1]:
            h = torch.addmm(bias, h, wt)
            if wet is not None:  # the skip layer: layer([e, h])
                h = acc(h, e, wet)
            h = h.relu_()
            for part, wct in zip(parts, wcts):
                h = acc(h, part, wct)
        bias, wt = plan[-1]
        return torch.addmm(bias, h, wt)

    _plan: dict | None = None

    def plan(self, widths: tuple[int, ...]) -> list:
        """The fused weights for feature parts of ``widths``: per block (folded bias (hidden,),
        W_h^T, W_e^T of the skip layer or None, [W_c^T per part]), then (bias, W_out^T). Views
        and small products of the parameters, made on every call unless :meth:`cached`."""
        k = self.embedder.out_dim
        out: list = []
        carry = None  # fc_c bias of the previous block, folded into the next bias
        for i, layer in enumerate(self.pts_linears):
            w, b = layer.weight, layer.bias
            wh = w[:, k:] if i - 1 in SKIPS else w
            bias = b if carry is None else b + wh @ carry
            wc, a, wcts = self.fc_c[i].weight, 0, []
            for n in widths:
                wcts.append(wc[:, a:a + n].t())
                a += n
            out.append((bias, wh.t(), w[:, :k].t() if i - 1 in SKIPS else None, wcts))
            carry = self.fc_c[i].bias
        o = self.output_linear
        out.append((o.bias + o.weight @ carry, o.weight.t()))
        return out

    @contextlib.contextmanager
    def cached(self) -> Iterator[MLP]:
        """Context: :meth:`plan` is made once per feature layout and reused (for a frozen map,
        whose weights do not change inside; ``SceneModel.frozen`` enters it)."""
        self._plan = {}
        try:
            yield self
        finally:
            self._plan = None


class MLPNoXYZ(nn.Module):
    """NICE-SLAM ``MLP_no_xyz`` (coarse): feature only, skip concat [c, h] at 2. (N, c_dim) -> (N, 1)."""

    def __init__(self, c_dim: int, cfg: DecodersConfig, generator: torch.Generator | None = None):
        super().__init__()
        hidden, n_blocks = cfg.hidden, cfg.n_blocks
        self.pts_linears = nn.ModuleList(
            [dense(c_dim, hidden, generator=generator)]
            + [dense(hidden + c_dim if i in SKIPS else hidden, hidden, generator=generator)
               for i in range(n_blocks - 1)])
        self.output_linear = dense(hidden, 1, "linear", generator)

    def forward(self, c: torch.Tensor) -> torch.Tensor:
        h = c
        for i, layer in enumerate(self.pts_linears):
            h = F.relu(layer(h))
            if i in SKIPS:
                h = torch.cat([c, h], -1)
        return self.output_linear(h)


class NiceDecoders(nn.Module):
    """middle (c_dim -> 1), fine (2 c_dim = [fine, middle] -> 1, a residual), color (c_dim -> 4,
    the first 3 used), and coarse when ``coarse=True``."""

    def __init__(self, cfg: DecodersConfig, c_dim: int = 32, coarse: bool = False,
                 generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        self.middle = MLP(c_dim, 1, cfg, generator)
        self.fine = MLP(2 * c_dim, 1, cfg, generator)
        self.color = MLP(c_dim, 4, cfg, generator)
        self.coarse = MLPNoXYZ(c_dim, cfg, generator) if coarse else None

    def geometry_parameters(self) -> list[nn.Parameter]:
        return list(self.middle.parameters()) + list(self.fine.parameters())

    def load_geometry(self, state: dict[str, dict[str, torch.Tensor]]) -> None:
        """Load {'middle': sd, 'fine': sd[, 'coarse': sd]} (e.g. our pretrained file)."""
        self.middle.load_state_dict(state["middle"])
        self.fine.load_state_dict(state["fine"])
        if self.coarse is not None and "coarse" in state:
            self.coarse.load_state_dict(state["coarse"])


def split_nice_state(model_sd: dict[str, torch.Tensor], kind: str) -> dict[str, dict[str, torch.Tensor]]:
    """NICE-SLAM checkpoint ``ckpt['model']`` -> per-decoder state dicts.

    kind 'middle_fine': ``decoder.coarse.*`` -> middle, ``decoder.fine.*`` -> fine.
    kind 'coarse': ``decoder.*`` -> coarse. Keys containing ``encoder`` are skipped.
    """
    out: dict[str, dict[str, torch.Tensor]] = {}
    for k, v in model_sd.items():
        if "encoder" in k:
            continue
        if kind == "middle_fine":
            if k.startswith("decoder.coarse."):
                out.setdefault("middle", {})[k[len("decoder.coarse."):]] = v
            elif k.startswith("decoder.fine."):
                out.setdefault("fine", {})[k[len("decoder.fine."):]] = v
        elif kind == "coarse" and k.startswith("decoder."):
            out.setdefault("coarse", {})[k[len("decoder."):]] = v
    return out


# NICE-SLAM's published ``pretrained/middle_fine.pt`` and ``coarse.pt`` are ConvONet training
# checkpoints (ConvONet's ``CheckpointIO.save``): {'model': the whole model's state dict (its point
# encoder's ``encoder.*`` and the decoders), 'optimizer': the Adam state, 'epoch_it', 'it': ints,
# 'loss_val_best': the best validation metric, a numpy float (an ``np.mean``)}. torch's
# weights_only unpickler refuses numpy scalars; these are the globals one needs, allowed for
# these files only: numpy's scalar constructor (``numpy.core.multiarray.scalar`` in a pickle
# written with numpy 1, as the published files were; ``numpy._core.multiarray.scalar`` with
# numpy 2), ``np.dtype`` and the dtype classes of float32 / float64 (whose state the pickle sets).
NUMPY_SCALAR_NAMES = ("numpy.core.multiarray.scalar", "numpy._core.multiarray.scalar")
NICE_SLAM_WEIGHTS = "the pretrained/ folder of https://github.com/cvg/nice-slam"


def numpy_scalar_globals() -> list:
    """The allow-list for :func:`torch.serialization.safe_globals` that lets a weights_only load
    read numpy float32 / float64 scalars, and nothing else of numpy."""
    scalar = np.float64(0.0).__reduce__()[0]
    return ([(scalar, name) for name in NUMPY_SCALAR_NAMES] + [np.dtype]
            + [type(np.dtype(t)) for t in (np.float32, np.float64)])


def load_nice_checkpoint(decoders: NiceDecoders, middle_fine: str | Path,
                         coarse: str | Path | None = None) -> None:
    """Load NICE-SLAM's published ``middle_fine.pt`` (and ``coarse.pt``) into ``decoders``.

    The files are read with ``weights_only=True``, numpy float scalars allowed
    (:func:`numpy_scalar_globals`). Raises DataError naming the file when it is missing,
    unreadable or lacks the expected keys/shapes.
    """
    paths = [("middle_fine", Path(middle_fine))] + ([("coarse", Path(coarse))] if coarse else [])
    for kind, path in paths:
        try:
            with torch.serialization.safe_globals(numpy_scalar_globals()):
                ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise DataError(missing_nice_weights(path, kind)) from None
        except Exception as e:  # noqa: BLE001 - any unpickling problem is a bad file
            refused = re.search(r"GLOBAL (\S+)", str(e))
            why = (f"it needs {refused.group(1)}, which a weights_only load does not allow" if refused
                   else f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:160]}")
            raise DataError(f"{path}: not a readable torch checkpoint ({why})") from None
        sd = ckpt.get("model", ckpt) if isinstance(ckpt, dict) else None
        if not isinstance(sd, dict):
            raise DataError(f"{path}: expected a dict with a 'model' state dict")
        parts = split_nice_state(sd, kind)
        names = ("middle", "fine") if kind == "middle_fine" else ("coarse",)
        for name in names:
            module = getattr(decoders, name)
            if module is None:
                continue
            if name not in parts:
                prefix = {"middle": "decoder.coarse.", "fine": "decoder.fine.", "coarse": "decoder."}[name]
                raise DataError(f"{path}: no keys starting with {prefix!r} (expected NICE-SLAM's "
                                f"{kind}.pt layout)")
            try:
                _load_matching(module, parts[name])
            except (RuntimeError, KeyError) as e:
                first = str(e).strip().splitlines()[0][:160]
                raise DataError(f"{path}: {name} decoder does not match ({first})") from None


def missing_nice_weights(path: str | Path, kind: str = "middle_fine") -> str:
    """The one-line error for a missing NICE-SLAM weight file: where NICE-SLAM publishes it, and
    our bundled decoders as the alternative."""
    return (f"{path}: NICE-SLAM's decoder weights not found (decoders.weights); {kind}.pt is in "
            f"{NICE_SLAM_WEIGHTS}, or use our bundled decoders: --set decoders.geometry=pretrained")


def _load_matching(module: nn.Module, sd: dict[str, torch.Tensor]) -> None:
    """Load every key the module has (strict on those; extra checkpoint keys are ignored, as
    NICE-SLAM's ``strict=False``), raising KeyError when one of ours is missing."""
    own = module.state_dict()
    missing = [k for k in own if k not in sd]
    if missing:
        raise KeyError(f"missing {missing[0]}")
    module.load_state_dict({k: sd[k] for k in own}, strict=True)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
