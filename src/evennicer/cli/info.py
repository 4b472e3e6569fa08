"""``evennicer info``: versions and the device a run would use."""

from __future__ import annotations

import platform

from .. import __version__
from .common import add_config_args, add_output_args, emit, load


def configure(p):
    add_config_args(p)
    add_output_args(p)


def main(args) -> int:
    import numpy as np
    import torch

    from ..device import select_device

    cfg = load(args)
    dev = select_device(cfg.device)
    info = {
        "evennicer": __version__,
        "python": platform.python_version(),
        "torch": torch.__version__,
        "numpy": np.__version__,
        "cuda_usable": bool(torch.cuda.is_available()),
        "cuda_devices": [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())],
        "device": str(dev),
        "cpu_threads": torch.get_num_threads(),
    }
    text = "\n".join(f"{k:<13} {v}" for k, v in info.items())
    emit(args, info, text)
    return 0
