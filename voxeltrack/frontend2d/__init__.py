"""The 2D front end: images of every view -> joint heatmaps (and appearance maps) for the 3D stage."""

from .features import (
    AppearanceModel,
    ColourAppearance,
    MobileNetV2Appearance,
    TfPoseAppearance,
    ensure_mobilenetv2_weights,
)
from .fetch import default_cache_dir, ensure_pose2sim_demo, fetch_package_members
from .frontend import FrontEnd, FrontEndOutput, find_peaks_2d, heatmap_size, sample_maps
from .learned import Network2DFrontEnd
from .network import Network2D, Network2DConfig, load_2d_network, save_2d_network
from .tfpose import TfPoseFrontEnd, coco_peaks, ensure_tfpose_model, network_input_size, parts_to_heatmaps
from .train2d import Augment, load_coco_keypoints, train_2d

__all__ = [
    "AppearanceModel",
    "Augment",
    "ColourAppearance",
    "FrontEnd",
    "FrontEndOutput",
    "MobileNetV2Appearance",
    "Network2D",
    "Network2DConfig",
    "Network2DFrontEnd",
    "TfPoseAppearance",
    "TfPoseFrontEnd",
    "coco_peaks",
    "default_cache_dir",
    "ensure_mobilenetv2_weights",
    "ensure_pose2sim_demo",
    "ensure_tfpose_model",
    "fetch_package_members",
    "find_peaks_2d",
    "heatmap_size",
    "load_2d_network",
    "load_coco_keypoints",
    "network_input_size",
    "parts_to_heatmaps",
    "sample_maps",
    "save_2d_network",
    "train_2d",
]
