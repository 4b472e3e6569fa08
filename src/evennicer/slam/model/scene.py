"""``SceneModel``: feature grids + decoders, queried per point and stage.

One trilinear lookup per point per level, shared by all decoders: the
middle feature is sampled once and fed to the middle decoder and, detached, to the fine decoder.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import torch
from torch import nn

from ...config.schema import DecodersConfig, GridConfig
from ...errors import DataError
from .decoders import NiceDecoders, load_nice_checkpoint, missing_nice_weights
from .grids import FeatureGrids
from .lookup import inside_bound, normalise, resolve_backend, trilinear

STAGES = ("coarse", "middle", "fine", "color")
OUTSIDE_RAW = -100.0  # outside the bound is empty space (alpha 0), never a wall
BUNDLED_WEIGHTS = Path(__file__).resolve().parents[2] / "assets" / "decoders_nice.pt"
WEIGHTS_FORMAT = "evennicer-decoders-1"


class SceneModel(nn.Module):
    """The neural scene: ``grids`` (:class:`FeatureGrids`) and ``decoders`` (:class:`NiceDecoders`).

    bound: (3, 2) enlarged scene bound (``grids.scene_bound``). ``seed`` seeds the grid and
    decoder initialisation (a private generator). ``dec_cfg.geometry`` chooses the middle/fine
    decoder weights: ``online`` (random, learned by the mapper), ``pretrained`` (our bundled
    file or ``dec_cfg.weights``), ``nice`` (NICE-SLAM's ``middle_fine.pt`` at ``dec_cfg.weights``,
    a file or a folder holding ``middle_fine.pt`` [and ``coarse.pt``]).
    """

    def __init__(self, grid_cfg: GridConfig, dec_cfg: DecodersConfig, bound: torch.Tensor,
                 device: torch.device | str = "cpu", seed: int = 0):
        super().__init__()
        gen = torch.Generator().manual_seed(int(seed))
        self.grid_cfg = grid_cfg
        self.dec_cfg = dec_cfg
        self.grids = FeatureGrids(grid_cfg, bound, generator=gen)
        self.decoders = NiceDecoders(dec_cfg, grid_cfg.c_dim, coarse=grid_cfg.use_coarse, generator=gen)
        if dec_cfg.geometry == "pretrained":
            load_geometry_weights(self.decoders, dec_cfg.weights)
        elif dec_cfg.geometry == "nice":
            load_nice_checkpoint(self.decoders, *nice_weight_files(dec_cfg, grid_cfg.use_coarse))
        self.to(device)
        self.backend = resolve_backend(grid_cfg.lookup, device)

    # ------------------------------------------------------------------ properties and helpers
    @property
    def bound(self) -> torch.Tensor:
        """(3, 2) float32 enlarged scene bound."""
        return self.grids.bound

    @property
    def device(self) -> torch.device:
        return self.grids.bound.device

    def grid_parameters(self, names: tuple[str, ...] | list[str] | None = None) -> dict[str, nn.Parameter]:
        """{level: Parameter (nz, ny, nx, C)} for optimiser groups / frustum masks."""
        return {n: self.grids[n] for n in (names or self.grids.names)}

    def decoder_parameters(self, name: str) -> list[nn.Parameter]:
        """Parameters of one decoder: 'middle', 'fine', 'color' or 'coarse'."""
        m = getattr(self.decoders, name)
        return [] if m is None else list(m.parameters())

    @contextlib.contextmanager
    def frozen(self) -> Iterator[SceneModel]:
        """Context: every parameter has requires_grad False inside (the tracker's frozen map);
        the previous flags are restored on exit. The decoders' fused weights are made once
        inside (``MLP.cached``): the weights must not change in the context."""
        flags = [(p, p.requires_grad) for p in self.parameters()]
        for p, _ in flags:
            p.requires_grad_(False)
        try:
            with contextlib.ExitStack() as stack:
                for m in (self.decoders.middle, self.decoders.fine, self.decoders.color):
                    stack.enter_context(m.cached())
                yield self
        finally:
            for p, f in flags:
                p.requires_grad_(f)

    def freeze(self) -> SceneModel:
        """requires_grad False on every parameter (permanently; undo with requires_grad_(True))."""
        return self.requires_grad_(False)

    def inside(self, points: torch.Tensor) -> torch.Tensor:
        """(N,) bool: strictly inside the bound on every axis."""
        return inside_bound(points, self.bound)

    # ------------------------------------------------------------------------------- querying
    def features(self, points: torch.Tensor, level: str,
                 grids: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """Trilinear feature (N, C) of one level at world points (N, 3)."""
        g = grids[level] if grids is not None and level in grids else self.grids[level]
        p_nor = normalise(points, self.grids.level_bound(level))
        return trilinear(g, p_nor, self.backend)

    def query(self, points: torch.Tensor, stage: str = "color",
              grids: dict[str, torch.Tensor] | None = None, autocast_bf16: bool = False,
              screen: float | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw occupancy (N,) and colour (N, 3) at world points (N, 3).

        stage: 'middle' (middle only), 'fine' (middle + fine residual), 'color' (fine occupancy
        plus the colour decoder), 'coarse'. Colour is zeros except in 'color'. Points not
        strictly inside the bound get raw occupancy -100 (alpha = 0: unknown space is
        not solid, so a camera beyond the bound still sees the map). ``grids`` optionally
        replaces levels by other tensors of the same shapes (e.g. a frustum-masked copy).
        ``screen`` (stage 'fine' only): the fine residual only at points whose middle occupancy
        is at least ``screen``; the others keep the middle one (see :meth:`_query_screened`).
        """
        if stage not in STAGES:
            raise ValueError(f"stage: expected one of {STAGES}, got {stage!r}")
        if screen is not None:
            if stage != "fine":
                raise ValueError(f"screen: only for stage 'fine', got {stage!r}")
            return self._query_screened(points, screen, grids, autocast_bf16)
        dec = self.decoders
        dtype = points.dtype
        zeros3 = points.new_zeros(points.shape[0], 3)
        if stage == "coarse":
            if dec.coarse is None:
                raise ValueError("stage 'coarse' needs grid.use_coarse: true")
            f = self.features(points, "coarse", grids)
            with _autocast(points, autocast_bf16):
                occ = dec.coarse(f)
            return self._mask_outside(points, occ.to(dtype).squeeze(-1)), zeros3

        f_mid = self.features(points, "middle", grids)
        f_fine = self.features(points, "fine", grids) if stage in ("fine", "color") else None
        f_col = self.features(points, "color", grids) if stage == "color" else None
        mlps = [dec.middle] + ([dec.fine] if f_fine is not None else [])
        mlps += [dec.color] if f_col is not None else []
        # the Fourier embedding stays float32: |p @ B| reaches tens of radians, where bf16's
        # 8-bit mantissa would put ~0.1 rad of error into every sin
        embs = _embed_all(mlps, points)
        with _autocast(points, autocast_bf16):
            occ = dec.middle(points, f_mid, embs[0])
            if f_fine is not None:
                occ = occ + dec.fine(points, (f_fine, f_mid.detach()), embs[1])
            rgb = dec.color(points, f_col, embs[2])[:, :3].to(dtype) if f_col is not None else zeros3
        return self._mask_outside(points, occ.to(dtype).squeeze(-1)), rgb

    def _query_screened(self, points: torch.Tensor, screen: float,
                        grids: dict[str, torch.Tensor] | None, autocast_bf16: bool
                        ) -> tuple[torch.Tensor, torch.Tensor]:
        """Stage 'fine', screened (the tracker's pruning pass, ``rendering.prune_screen``): the
        middle decoder everywhere, the fine lookup and residual only where the middle raw
        occupancy is >= ``screen``. Below it alpha_middle = sigmoid(10 raw) is tiny (2e-35 at
        -8); the points kept out are free space, whose largest fine occupancy ``benchmarks/slam_speed.py
        --scene`` prints (docs/benchmarks.md, "SLAM speed"). Occupancy (N,), zeros."""
        dec = self.decoders
        f_mid = self.features(points, "middle", grids)
        with _autocast(points, autocast_bf16):
            occ = dec.middle(points, f_mid, dec.middle.embedder(points)).squeeze(-1)
        sel = (occ >= screen).nonzero().squeeze(1)
        if sel.numel():
            p_s = points[sel]
            f_fine = self.features(p_s, "fine", grids)
            emb = dec.fine.embedder(p_s)
            with _autocast(points, autocast_bf16):
                res = dec.fine(p_s, (f_fine, f_mid.detach()[sel]), emb).squeeze(-1)
            occ = occ.index_add(0, sel, res.to(occ.dtype))
        return self._mask_outside(points, occ.to(points.dtype)), points.new_zeros(points.shape[0], 3)

    def _mask_outside(self, points: torch.Tensor, occ: torch.Tensor) -> torch.Tensor:
        return torch.where(self.inside(points), occ, occ.new_full((), OUTSIDE_RAW))

    # ------------------------------------------------------------------------------ persistence
    @classmethod
    def from_state_dict(cls, state: dict[str, torch.Tensor], grid_cfg: GridConfig,
                        dec_cfg: DecodersConfig, device: torch.device | str = "cpu") -> SceneModel:
        """Rebuild a model saved with ``state_dict()`` (the bound is read from the state), built
        on ``device`` so that its lookup backend is the one of that device."""
        import dataclasses

        online = dataclasses.replace(dec_cfg, geometry="online")  # weights come from the state
        model = cls(grid_cfg, online, state["grids.bound"].cpu(), device=device)
        model.load_state_dict(state)
        model.dec_cfg = dec_cfg
        return model


def _embed_all(mlps: list, points: torch.Tensor) -> list[torch.Tensor]:
    """The positional embeddings of the decoders (each contiguous: the strided split of one
    shared matmul measured slower in the matmuls that follow)."""
    return [m.embedder(points) for m in mlps]


def _autocast(points: torch.Tensor, enabled: bool):
    if not enabled:
        return contextlib.nullcontext()
    return torch.autocast(points.device.type, dtype=torch.bfloat16)


def nice_weight_files(dec_cfg: DecodersConfig, use_coarse: bool) -> tuple[Path, Path | None]:
    """(middle_fine.pt, coarse.pt or None) of ``decoders.geometry: nice``: ``decoders.weights``
    is the file or the folder holding both; coarse.pt only with ``use_coarse`` and when present.
    Raises the one-line DataError when middle_fine.pt is missing (``evennicer run`` calls this
    before it reads the dataset)."""
    if not dec_cfg.weights:
        raise DataError("decoders.weights: geometry 'nice' needs the path of NICE-SLAM's "
                        "middle_fine.pt (or of the folder holding it)")
    w = Path(dec_cfg.weights)
    mf, co = (w / "middle_fine.pt", w / "coarse.pt") if w.is_dir() else (w, w.parent / "coarse.pt")
    if not mf.is_file():
        raise DataError(missing_nice_weights(mf))
    return mf, co if use_coarse and co.is_file() else None


def load_geometry_weights(decoders: NiceDecoders, path: str | Path | None = None) -> dict:
    """Load our pretrained middle/fine decoder file (``pretrain-decoders`` output; default the
    bundled ``assets/decoders_nice.pt``). Returns its metadata."""
    p = Path(path) if path else BUNDLED_WEIGHTS
    if not p.is_file():
        if path is None:
            raise DataError(f"{p}: the bundled pretrained decoders are missing; run "
                            "`evennicer pretrain-decoders` or use decoders.geometry: online")
        raise DataError(f"{p}: decoder weights not found")
    try:
        ck = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001
        raise DataError(f"{p}: not a readable torch file ({type(e).__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != WEIGHTS_FORMAT:
        raise DataError(f"{p}: expected an evennicer decoder file (format {WEIGHTS_FORMAT!r}); "
                        "for NICE-SLAM's middle_fine.pt use decoders.geometry: nice")
    try:
        decoders.load_geometry(ck)
    except (RuntimeError, KeyError) as e:
        first = str(e).strip().splitlines()[0][:160]
        raise DataError(f"{p}: decoder shapes do not match the config ({first})") from None
    return dict(ck.get("meta", {}))
