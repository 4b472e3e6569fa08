"""Event-Net: the U-Net event generator of EvenNICER-SLAM.

The layout follows the milesial Pytorch-UNet code the authors used, including its parameter
names, so that a state dict saved by the authors' ``UNet_2heads`` (base width 64) loads:

* ``inc``: DoubleConv 6 -> b
* ``down1``..``down4``: MaxPool2d(2) + DoubleConv, b -> 2b -> 4b -> 8b -> 8b (bilinear, factor 2)
* head 1 (counts): ``up1``..``up4`` = Up(16b, 4b), Up(8b, 2b), Up(4b, b), Up(2b, b); ``outc`` 1x1 b -> 2
* head 2 (existence, optional): ``up1_2``..``up4_2``, ``outc_2``, the same shapes

DoubleConv keys: ``double_conv.{0,3}.weight`` (conv3x3, no bias) and
``double_conv.{1,4}.{weight,bias,running_mean,running_var,num_batches_tracked}`` (BatchNorm).
Other namings of the second decoder are renamed by :func:`load_authors_state_dict`.

Inputs are RGB in [0, 1] without other normalisation: ``x = cat([ref, cur], 1)`` (B, 6, h, w).
Outputs: ``events`` (B, 2, h, w) linear counts [negative, positive]; with two heads the
prediction is ``events * sigmoid(head2)[:, 1:2]`` (the tracker's soft gating),
times ``out_scale`` (1 for the authors' weights; the area factor for ours, see ``train.py``).
"""

from __future__ import annotations

import re

import torch
import torch.nn.functional as F
from torch import nn

from ..errors import DataError

MIN_SIZE = 16  # four 2x max-pools need at least 16 pixels per side


class DoubleConv(nn.Module):
    """(conv3x3 no bias -> BN -> ReLU) x 2. ``(B, cin, h, w) -> (B, cout, h, w)``."""

    def __init__(self, cin: int, cout: int, mid: int | None = None):
        super().__init__()
        mid = cout if mid is None else mid
        self.double_conv = nn.Sequential(
            nn.Conv2d(cin, mid, kernel_size=3, padding=1, bias=False),
            nn.BatchNorm2d(mid),
            nn.ReLU(inplace=True),
            nn.Conv2d(mid, cout, kernel_size=3, padding=1, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU(inplace=True),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.double_conv(x)


class Down(nn.Module):
    """MaxPool2d(2) then DoubleConv. ``(B, cin, h, w) -> (B, cout, h//2, w//2)``."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.maxpool_conv = nn.Sequential(nn.MaxPool2d(2), DoubleConv(cin, cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.maxpool_conv(x)


class Up(nn.Module):
    """Bilinear x2 (align_corners=True), pad to the skip's size, cat [skip, up], DoubleConv
    with mid = cin / 2. ``cin`` counts the concatenated channels."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.up = nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True)
        self.conv = DoubleConv(cin, cout, cin // 2)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        x = self.up(x)
        dy = skip.shape[2] - x.shape[2]
        dx = skip.shape[3] - x.shape[3]
        x = F.pad(x, [dx // 2, dx - dx // 2, dy // 2, dy - dy // 2])
        return self.conv(torch.cat([skip, x], dim=1))


class OutConv(nn.Module):
    """1x1 convolution with bias."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, kernel_size=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class EventUNet(nn.Module):
    """U-Net event generator: ``forward(ref (B,3,h,w), cur (B,3,h,w)) -> (B,2,h,w)`` counts.

    ``base``: width of the first level (64 in the paper; 16 or 32 for CPU).
    ``heads``: 1 = counts only; 2 = counts and an "event exists" head (authors' UNet_2heads).
    Sizes down to 16x16 work, odd ones included (Up pads to the skip tensor).
    """

    def __init__(self, base: int = 16, heads: int = 2, in_channels: int = 6, out_channels: int = 2):
        super().__init__()
        if heads not in (1, 2):
            raise ValueError(f"heads must be 1 or 2, got {heads}")
        b = int(base)
        self.base, self.heads = b, int(heads)
        # counts per output pixel = out_scale x network output. 1.0 for the authors' weights;
        # ours regress per-full-resolution-pixel counts and store the area factor (a plain
        # attribute, not in the state dict, so the authors' key set is unchanged).
        self.out_scale = 1.0
        self.inc = DoubleConv(in_channels, b)
        self.down1 = Down(b, 2 * b)
        self.down2 = Down(2 * b, 4 * b)
        self.down3 = Down(4 * b, 8 * b)
        self.down4 = Down(8 * b, 8 * b)  # 16b // factor, factor = 2 (bilinear)
        self.up1, self.up2, self.up3, self.up4, self.outc = self._decoder(b, out_channels)
        if self.heads == 2:
            self.up1_2, self.up2_2, self.up3_2, self.up4_2, self.outc_2 = self._decoder(b, out_channels)

    @staticmethod
    def _decoder(b: int, cout: int) -> tuple[nn.Module, ...]:
        return Up(16 * b, 4 * b), Up(8 * b, 2 * b), Up(4 * b, b), Up(2 * b, b), OutConv(b, cout)

    def raw(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``x (B, 6, h, w)`` -> ``(events (B, 2, h, w), existence logits (B, 2, h, w) | None)``."""
        if x.shape[-2] < MIN_SIZE or x.shape[-1] < MIN_SIZE:
            raise ValueError(f"Event-Net input {tuple(x.shape[-2:])} is smaller than {MIN_SIZE}x{MIN_SIZE}")
        x1 = self.inc(x)
        x2 = self.down1(x1)
        x3 = self.down2(x2)
        x4 = self.down3(x3)
        x5 = self.down4(x4)
        ev = self.outc(self.up4(self.up3(self.up2(self.up1(x5, x4), x3), x2), x1))
        if self.heads == 1:
            return ev, None
        lg = self.outc_2(self.up4_2(self.up3_2(self.up2_2(self.up1_2(x5, x4), x3), x2), x1))
        return ev, lg

    @staticmethod
    def combine(events: torch.Tensor, logits: torch.Tensor | None) -> torch.Tensor:
        """The prediction: ``events * sigmoid(logits)[:, 1:2]`` (or ``events`` with one head)."""
        return events if logits is None else events * torch.sigmoid(logits[:, 1:2])

    def forward(self, ref: torch.Tensor, cur: torch.Tensor) -> torch.Tensor:
        """``ref, cur (B, 3, h, w)`` RGB in [0, 1] -> ``(B, 2, h, w)`` [negative, positive]."""
        pred = self.combine(*self.raw(torch.cat([ref, cur], dim=1)))
        return pred if self.out_scale == 1.0 else pred * self.out_scale


# --------------------------------------------------------------------------- authors' weights

# Alternative names for the second decoder that a UNet_2heads state dict might use, mapped to
# ours. Tried in order; the first pattern that matches any key wins.
_HEAD2_PATTERNS: list[tuple[str, str]] = [
    (r"^up([1-4])_2\.", r"up\1_2."),      # ours (and the most plausible authors' naming)
    (r"^up([1-4])2\.", r"up\1_2."),       # up12, up22, ...
    (r"^up([1-4])_b\.", r"up\1_2."),
    (r"^up([1-4])_mask\.", r"up\1_2."),
    (r"^up([1-4])_cls\.", r"up\1_2."),
    (r"^outc_?2\.", "outc_2."),
    (r"^outc_?b\.", "outc_2."),
    (r"^outc_mask\.", "outc_2."),
    (r"^outc_cls\.", "outc_2."),
]
# head 1 written with a suffix too (up1_1, outc_1, outc1)
_HEAD1_PATTERNS: list[tuple[str, str]] = [
    (r"^up([1-4])_1\.", r"up\1."),
    (r"^outc_?1\.", "outc."),
]


def rename_authors_keys(sd: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Map a milesial / UNet_2heads state dict's keys onto :class:`EventUNet`'s.

    Strips a ``module.`` (DataParallel) prefix, then renames suffixed decoders (see the
    patterns above). Keys that already match are kept.
    """
    out: dict[str, torch.Tensor] = {}
    for k, v in sd.items():
        k2 = k[len("module."):] if k.startswith("module.") else k
        for pat, rep in _HEAD1_PATTERNS + _HEAD2_PATTERNS:
            if re.match(pat, k2):
                k2 = re.sub(pat, rep, k2)
                break
        out[k2] = v
    return out


def infer_architecture(sd: dict[str, torch.Tensor], source: str = "state dict") -> tuple[int, int]:
    """``(base, heads)`` of a state dict in our naming (after :func:`rename_authors_keys`)."""
    w = sd.get("inc.double_conv.0.weight")
    if w is None or w.ndim != 4:
        raise DataError(f"{source}: no inc.double_conv.0.weight, not an Event-Net U-Net state dict")
    heads = 2 if any(k.startswith("outc_2.") for k in sd) else 1
    return int(w.shape[0]), heads


def load_authors_state_dict(model: EventUNet, sd: dict[str, torch.Tensor],
                            source: str = "state dict") -> None:
    """Load a state dict saved by the authors' ``UNet_2heads`` (or ``UNet``) into ``model``,
    renaming keys if needed; strict (every key and shape must match), else :class:`DataError`."""
    sd = rename_authors_keys(sd)
    base, heads = infer_architecture(sd, source)
    if (base, heads) != (model.base, model.heads):
        raise DataError(f"{source}: weights are for a U-Net with base {base} and {heads} head(s), "
                        f"but the model has base {model.base} and {model.heads} head(s)")
    own = model.state_dict()
    missing = sorted(set(own) - set(sd))
    extra = sorted(set(sd) - set(own))
    bad = [k for k in own if k in sd and tuple(sd[k].shape) != tuple(own[k].shape)]
    if missing or extra or bad:
        what = (f"missing {missing[:3]}" if missing else f"unexpected {extra[:3]}" if extra
                else f"shape mismatch at {bad[:3]}")
        raise DataError(f"{source}: not an Event-Net U-Net state dict ({what})")
    model.load_state_dict(sd, strict=True)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())
