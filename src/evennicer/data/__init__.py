"""Layer 2: the Frame record, dataset readers, trajectory I/O and synthetic scenes (``data.synth``)."""

from ..config import CameraConfig, DataConfig
from .frame import Dataset, Frame, FrameSource, SparseRGBD
from .replica import ReplicaDataset, SyntheticDataset, camera_from_config
from .rpg import RPGDataset, RPGDenseDataset, RPGEventDataset
from .tum import TUMDataset

READERS = {"replica": ReplicaDataset, "synthetic": SyntheticDataset, "tum": TUMDataset,
           "rpg": RPGDataset, "rpg_event": RPGEventDataset, "rpg_event_dense": RPGDenseDataset}


def open_dataset(camera: CameraConfig, data: DataConfig) -> Dataset:
    """The reader named by ``data.dataset`` over ``data.path``."""
    return READERS[data.dataset](camera, data)


__all__ = ["Dataset", "Frame", "FrameSource", "READERS", "RPGDataset", "RPGDenseDataset", "RPGEventDataset",
           "ReplicaDataset", "SparseRGBD", "SyntheticDataset", "TUMDataset", "camera_from_config",
           "open_dataset"]
