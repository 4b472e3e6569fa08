"""evennicer: event-aided dense neural RGB-D SLAM (EvenNICER-SLAM) in PyTorch.

Layers, each importing only the ones before it:
``config`` -> ``geometry`` -> ``data`` -> ``events`` -> ``slam`` -> ``eval`` -> ``bench`` -> ``cli``.
"""

__version__ = "0.1.0"
