"""Scene model: feature grids, decoders, trilinear lookup.

Public API: :class:`SceneModel` (``query(points, stage) -> (raw (N,), rgb (N, 3))``),
:class:`FeatureGrids`, :func:`scene_bound`, :func:`estimate_bound`, :class:`NiceDecoders`,
:func:`load_nice_checkpoint`, :func:`nice_weight_files`, :func:`trilinear`, :func:`normalise`.
"""

from .decoders import MLP, MLPNoXYZ, NiceDecoders, count_parameters, load_nice_checkpoint, split_nice_state
from .grids import FeatureGrids, enlarge_bound, estimate_bound, grid_counts, scene_bound
from .lookup import normalise, trilinear
from .scene import OUTSIDE_RAW, STAGES, SceneModel, load_geometry_weights, nice_weight_files

__all__ = [
    "MLP", "MLPNoXYZ", "NiceDecoders", "count_parameters", "load_nice_checkpoint", "split_nice_state",
    "FeatureGrids", "enlarge_bound", "estimate_bound", "grid_counts", "scene_bound",
    "normalise", "trilinear", "OUTSIDE_RAW", "STAGES", "SceneModel", "load_geometry_weights",
    "nice_weight_files",
]
