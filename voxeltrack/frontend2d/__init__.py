"""The 2D front end: images of every view -> joint heatmaps (and appearance maps) for the 3D stage."""

from .features import AppearanceModel, ColourAppearance, MobileNetV2Appearance, TfPoseAppearance
from .fetch import default_cache_dir, ensure_pose2sim_demo, fetch_package_members
from .frontend import FrontEnd, FrontEndOutput, find_peaks, heatmap_size, sample_maps
from .tfpose import TfPoseFrontEnd, coco_peaks, ensure_tfpose_model, network_input_size, parts_to_heatmaps

__all__ = [
    "AppearanceModel",
    "ColourAppearance",
    "FrontEnd",
    "FrontEndOutput",
    "MobileNetV2Appearance",
    "TfPoseAppearance",
    "TfPoseFrontEnd",
    "coco_peaks",
    "default_cache_dir",
    "ensure_pose2sim_demo",
    "ensure_tfpose_model",
    "fetch_package_members",
    "find_peaks",
    "heatmap_size",
    "network_input_size",
    "parts_to_heatmaps",
    "sample_maps",
]
