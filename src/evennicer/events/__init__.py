"""Layer 3: event simulator, event I/O, event images and event generators (analytic, U-Net)."""
