"""Synthetic training data for the 3D networks: poses, camera rigs, and heatmaps of corrupted projections.

- ``bodies``: a forward-kinematics pose sampler with activity priors (``sample_poses``), and people moving
  from posture to posture (``sample_motions``).
- ``cameras``: the real rigs at hand and random ones (``real_rigs``, ``random_rig``, ``floor_space``).
- ``corruption``: how detections fail (``Corruption``).
- ``scenes``: people placed, projected, detected and rendered (``make_scene`` -> ``Scene``).
"""

from .bodies import ACTIVITIES, sample_motions, sample_poses
from .cameras import RigArrays, floor_space, panoptic_to_z_up, random_rig, real_rigs, real_space
from .corruption import CorruptedDetections, Corruption, corrupt, hidden_joints, self_hidden_joints
from .scenes import Placement, Scene, default_floor_z, frame_detections, make_scene, place_people

__all__ = [
    "ACTIVITIES",
    "Corruption",
    "CorruptedDetections",
    "Placement",
    "RigArrays",
    "Scene",
    "corrupt",
    "default_floor_z",
    "floor_space",
    "frame_detections",
    "hidden_joints",
    "make_scene",
    "panoptic_to_z_up",
    "place_people",
    "random_rig",
    "real_rigs",
    "real_space",
    "sample_motions",
    "sample_poses",
    "self_hidden_joints",
]
