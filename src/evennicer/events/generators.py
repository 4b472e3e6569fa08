"""Event generators: ``f(ref (B,3,h,w), cur (B,3,h,w)) -> (B,2,h,w)`` [negative, positive]
counts, differentiable with respect to ``cur``. Two implementations:

* :class:`AnalyticEventGenerator`: the closed-form ESIM count without flooring,
  no parameters, no domain gap.
* :class:`~evennicer.events.unet.EventUNet`: the paper's Event-Net, with weights
  trained by ``evennicer train-eventnet``; a default set ships in ``evennicer/assets``.

:func:`build_generator` makes the tracker's generator from an :class:`EventsConfig`: frozen
parameters, eval mode (BatchNorm uses running statistics), on the given device.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import torch
from torch import nn

from ..config.schema import EventsConfig
from ..errors import ConfigError, DataError
from .images import GRAY_WEIGHTS
from .unet import EventUNet, infer_architecture, load_authors_state_dict, rename_authors_keys

ASSETS = Path(__file__).resolve().parents[1] / "assets"
WEIGHTS_FORMAT = "evennicer-eventnet"


class EventGenerator(Protocol):
    """``__call__(ref (B,3,h,w), cur (B,3,h,w)) -> (B,2,h,w)`` counts [negative, positive]."""

    def __call__(self, ref: torch.Tensor, cur: torch.Tensor) -> torch.Tensor: ...


def clamp_unit_st(x: torch.Tensor) -> torch.Tensor:
    """Clamp to [0, 1] in the forward pass, identity gradient in the backward pass
    (straight-through). A render at 1.05 that should be darker still gets a gradient, and the
    gradient of ``ln(gray + eps)`` is taken at the clamped value, so it stays <= 1/eps."""
    return x + (x.clamp(0.0, 1.0) - x).detach()


def gray(rgb: torch.Tensor) -> torch.Tensor:
    """``(B, 3, h, w)`` RGB -> ``(B, 1, h, w)`` gray, Y = 0.299 R + 0.587 G + 0.114 B."""
    w = torch.tensor(GRAY_WEIGHTS, dtype=rgb.dtype, device=rgb.device).view(1, 3, 1, 1)
    return (rgb * w).sum(dim=1, keepdim=True)


def log_gray(rgb: torch.Tensor, eps: float = 1e-3) -> torch.Tensor:
    """``(B, 3, h, w)`` -> ``(B, 1, h, w)``: ln(gray(clamp01(rgb)) + eps), straight-through clamp."""
    return torch.log(gray(clamp_unit_st(rgb)) + eps)


class AnalyticEventGenerator(nn.Module):
    """Closed-form event counts of one brightness change:

    ``dL = ln(gray(cur) + eps) - ln(gray(ref) + eps)``; ``[neg, pos] = [relu(-dL), relu(dL)] / C``.

    For one frame pair this is the per-pair ESIM count before flooring. ``gain`` multiplies the
    counts: 1 for per-pixel counts (GT point-sampled with NEAREST, or full resolution); about
    1/s^2 when the GT is area-summed to the low resolution, since each low-resolution pixel then
    holds the events of that many full-resolution pixels (the tracker's is
    :func:`prediction_gain`). Inputs are clamped to
    [0, 1] straight-through (:func:`clamp_unit_st`): renders can leave [0, 1], the forward value
    matches what a camera would record, and the gradient still flows. ``relu`` has zero gradient
    where the change has the other sign; the other channel carries it, so ``cur`` always gets a
    gradient where the prediction is non-zero. No parameters.
    """

    def __init__(self, contrast: float = 0.1, eps: float = 1e-3, gain: float = 1.0):
        super().__init__()
        if contrast <= 0:
            raise ValueError(f"contrast must be > 0, got {contrast}")
        self.contrast = float(contrast)
        self.eps = float(eps)
        self.gain = float(gain)

    def forward(self, ref: torch.Tensor, cur: torch.Tensor) -> torch.Tensor:
        """``ref, cur (B, 3, h, w)`` -> ``(B, 2, h, w)`` [negative, positive] (float counts)."""
        d = log_gray(cur, self.eps) - log_gray(ref, self.eps)
        return torch.cat([torch.relu(-d), torch.relu(d)], dim=1) * (self.gain / self.contrast)


# --------------------------------------------------------------------------- weights files

def bundled_weights(base: int, heads: int) -> Path:
    """Path of the shipped weights for ``(base, heads)`` inside the package (never downloaded)."""
    return ASSETS / f"eventnet_base{base}_{heads}head.pt"


def available_bundled() -> list[Path]:
    return sorted(ASSETS.glob("eventnet_*.pt"))


def read_weights(path: str | Path) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a weights file: ours (``{"format": ..., "state_dict": ..., "meta": ...}``) or a bare
    state dict (the authors' ``.pth``). Returns ``(state dict in our naming, meta)``."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: Event-Net weights file is missing")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise DataError(f"{path}: not a PyTorch weights file ({type(e).__name__})") from None
    meta: dict = {}
    if isinstance(obj, dict) and obj.get("format") == WEIGHTS_FORMAT:
        sd, meta = obj.get("state_dict"), dict(obj.get("meta") or {})
    elif isinstance(obj, dict) and isinstance(obj.get("model"), dict) and "optimizer" in obj:
        sd, meta = obj["model"], dict(obj.get("meta") or {})  # a train-eventnet checkpoint
    else:
        sd = obj
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise DataError(f"{path}: expected a state dict of tensors (Event-Net weights)")
    return rename_authors_keys(sd), meta


def load_unet(path: str | Path, base: int | None = None, heads: int | None = None,
              area_factor: float | None = None) -> EventUNet:
    """Build an :class:`EventUNet` of the file's architecture and load it (strictly).
    ``base``/``heads``, when given, must match the file, else :class:`DataError`.

    ``out_scale`` (the multiplier of the network output): ``area_factor`` when given, else the
    file's meta value (our files: the area factor of the training scale; a bare state dict: 1).
    Our networks regress counts per full-resolution pixel, so the same weights serve area-summed
    GT at any scale (``area_factor`` = (H W)/(h w)) and per-pixel GT (``area_factor`` = 1).
    The tracker's generator always passes :func:`prediction_gain` (:func:`build_generator`).
    """
    sd, meta = read_weights(path)
    fb, fh = infer_architecture(sd, str(path))
    if (base is not None and base != fb) or (heads is not None and heads != fh):
        eb, eh = (fb if base is None else base), (fh if heads is None else heads)
        raise DataError(f"{path}: weights are for base {fb} with {fh} head(s), expected base "
                        f"{eb} with {eh} head(s)")
    model = EventUNet(base=fb, heads=fh)
    load_authors_state_dict(model, sd, source=str(path))
    model.out_scale = float(area_factor if area_factor is not None else meta.get("out_scale", 1.0))
    return model


def save_weights(path: str | Path, model: EventUNet, meta: dict | None = None) -> None:
    """Write ``model``'s weights atomically in our format (float32 state dict + meta)."""
    from ..runs import atomic_path

    obj = {"format": WEIGHTS_FORMAT, "version": 1,
           "state_dict": {k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
           "meta": {"base": model.base, "heads": model.heads, "out_scale": model.out_scale, **(meta or {})}}
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def prediction_gain(cfg: EventsConfig) -> float:
    """The gain of the tracker's generator, decided here only, from how the target is
    down-sampled (``events.downsample``). Generators predict counts per full-resolution pixel
    (our U-Nets regress that density, the authors' was trained at full resolution, the analytic
    model is per pixel); an area-summed target (``area``) holds the events of about ``1 / s^2``
    full-resolution pixels per event-render pixel (44.4 at s = 0.15), a point-sampled one
    (``nearest``, the original's) of one. 1 at full resolution."""
    if cfg.downsample == "nearest" or cfg.scale >= 1.0 or cfg.scale <= 0:
        return 1.0
    return 1.0 / (cfg.scale * cfg.scale)


def build_generator(cfg: EventsConfig, device: torch.device | str = "cpu") -> nn.Module:
    """The tracker's event generator: ``cfg.generator`` = ``analytic`` or ``unet``.

    For ``unet``, ``cfg.weights`` (a path, ours or the authors') or, when None, the bundled file
    for ``(cfg.unet_base, cfg.unet_heads)``. Parameters are frozen (``requires_grad_(False)``)
    and the module is in eval mode; gradients still flow to the input ``cur``. The predictions
    are multiplied by :func:`prediction_gain` (the analytic model's ``gain``, the U-Net's
    ``out_scale``), whatever a weights file says.
    """
    gain = prediction_gain(cfg)
    if cfg.generator == "analytic":
        gen: nn.Module = AnalyticEventGenerator(contrast=cfg.contrast, gain=gain)
    elif cfg.generator == "unet":
        if cfg.weights:
            path = Path(cfg.weights)
        else:
            path = bundled_weights(cfg.unet_base, cfg.unet_heads)
            if not path.is_file():
                have = ", ".join(p.name for p in available_bundled()) or "none"
                raise ConfigError(f"events.weights: no bundled Event-Net for unet_base={cfg.unet_base}, "
                                  f"unet_heads={cfg.unet_heads} (bundled: {have}); give a weights file")
        gen = load_unet(path, base=cfg.unet_base, heads=cfg.unet_heads, area_factor=gain)
    else:  # the config loader already checks choices
        raise ConfigError(f"events.generator: expected analytic or unet, got {cfg.generator!r}")
    gen = gen.to(device).eval()
    gen.requires_grad_(False)
    return gen
