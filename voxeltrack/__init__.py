"""VoxelTrack: multi-person 3D pose estimation and tracking from a few calibrated cameras."""

from .camera import Camera, look_at, project
from .poses import Poses3D
from .volume import Space

__all__ = ["Camera", "Poses3D", "Space", "look_at", "project"]
__version__ = "0.1.0"
