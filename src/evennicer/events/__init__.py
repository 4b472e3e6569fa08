"""Layer 3: event simulator, event I/O, event images and event generators (analytic, U-Net)."""

from .attach import attach_events
from .dataset import DatasetEvents, simulate_dataset
from .esim import EventSimulator
from .event_images_h5 import EventImages, EventImageWriter, write_event_images_h5
from .event_pngs import event_png_name, list_event_pngs, read_event_png, write_event_png, write_event_pngs
from .eventset import Events
from .images import (
    area_mean,
    area_sum,
    gaussian_blur,
    gaussian_blur_uint8,
    gaussian_kernel,
    integrate,
    integrate_windows,
    nearest_downsample,
)
from .intensity import esim_py_log_image, log_intensity
from .pairs import esim_py_pair, pair_counts
from .raw_readers import read_events
from .raw_writers import EventStreamWriter, write_events_h5
from .sequences import iter_frames_events, iter_scene_events, simulate_sequence

__all__ = [
    "DatasetEvents", "EventImageWriter", "EventImages", "EventSimulator", "EventStreamWriter", "Events",
    "area_mean", "area_sum", "attach_events", "esim_py_log_image", "esim_py_pair", "event_png_name",
    "gaussian_blur", "gaussian_blur_uint8", "gaussian_kernel", "integrate", "integrate_windows",
    "iter_frames_events", "iter_scene_events", "list_event_pngs", "log_intensity", "nearest_downsample",
    "pair_counts", "read_event_png", "read_events", "simulate_dataset", "simulate_sequence",
    "write_event_images_h5", "write_event_png", "write_event_pngs", "write_events_h5",
]
