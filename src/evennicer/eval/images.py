"""PSNR and SSIM (scikit-image) of rendered frames against ground-truth images."""

from __future__ import annotations

import numpy as np


def psnr(pred: np.ndarray, gt: np.ndarray) -> float:
    """PSNR (dB) of (H, W, 3) images in [0, 1]."""
    from skimage.metrics import peak_signal_noise_ratio

    return float(peak_signal_noise_ratio(np.asarray(gt, np.float64), np.clip(np.asarray(pred, np.float64),
                                                                             0, 1), data_range=1.0))


def ssim(pred: np.ndarray, gt: np.ndarray) -> float:
    """SSIM of (H, W, 3) images in [0, 1] (Gaussian-free default window, 7 px or the image size)."""
    from skimage.metrics import structural_similarity

    gt = np.asarray(gt, np.float64)
    win = min(7, *gt.shape[:2])
    win = win if win % 2 == 1 else win - 1
    return float(structural_similarity(gt, np.clip(np.asarray(pred, np.float64), 0, 1), data_range=1.0,
                                       channel_axis=2, win_size=win))


def pick_frames(n: int, count: int) -> np.ndarray:
    """``count`` evenly spaced indices into range(n) (all when count >= n)."""
    if count <= 0 or n == 0:
        return np.zeros(0, dtype=int)
    if count >= n:
        return np.arange(n)
    return np.unique(np.round(np.linspace(0, n - 1, count)).astype(int))
