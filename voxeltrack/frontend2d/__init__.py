"""The 2D front end: images of every view -> joint heatmaps (and appearance maps) for the 3D stage."""

from .fetch import default_cache_dir, ensure_pose2sim_demo, fetch_package_members
from .frontend import FrontEnd, FrontEndOutput, find_peaks, heatmap_size, render_peaks
from .tfpose import TfPoseFrontEnd, coco_peaks, ensure_tfpose_model, network_input_size

__all__ = [
    "FrontEnd",
    "FrontEndOutput",
    "TfPoseFrontEnd",
    "coco_peaks",
    "default_cache_dir",
    "ensure_pose2sim_demo",
    "ensure_tfpose_model",
    "fetch_package_members",
    "find_peaks",
    "heatmap_size",
    "network_input_size",
    "render_peaks",
]
