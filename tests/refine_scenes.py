"""Scenes the refinement tests share: a ring of cameras, standing people, exact detections, and what counts as
a cross-person joint."""

import numpy as np

from voxeltrack.camera import look_at, project_views
from voxeltrack.io.detections import FrameDetections
from voxeltrack.skeleton import NUM_JOINTS, J
from voxeltrack.training.synthetic import sample_poses


def ring_cameras(num: int = 5, radius: float = 5000.0):
    """Cameras on a ring at 2.5 m height looking at the origin, 1920x1080."""
    return [
        look_at(
            f"c{i}",
            np.array([radius * np.cos(a), radius * np.sin(a), 2500.0]),
            np.array([0.0, 0.0, 1000.0]),
            focal=1400.0,
            image_size=(1920, 1080),
        )
        for i, a in enumerate(np.linspace(0, 2 * np.pi, num, endpoint=False))
    ]


def standing_people(offsets):
    """Standing people (feet on z = 0) with their roots at the given (x, y) offsets, mm."""
    poses = sample_poses(np.random.default_rng(0), len(offsets), activities={"standing": 1.0})
    return np.stack([p + np.array([x, y, 0.0]) for p, (x, y) in zip(poses, offsets, strict=True)])


def exact_detections(cameras, world, hidden=None):
    """Exact grouped detections of every person in every view; ``hidden`` (V, P, J) joints not detected."""
    V, P = len(cameras), len(world)
    pixels = project_views(cameras, world.reshape(-1, 3))[0].reshape(V, P, NUM_JOINTS, 2)
    score = np.ones((V, P, NUM_JOINTS))
    if hidden is not None:
        score[hidden] = 0.0
    return [FrameDetections(people=np.concatenate([pixels[v], score[v][..., None]], axis=-1)) for v in range(V)]


def cross_person_joints(joints, world):
    """Joints (P, J) nearer another person's same joint than their own person's (poses matched by order)."""
    d = np.linalg.norm(joints[:, None] - world[None], axis=-1)  # (P, G, J)
    own = d[np.arange(len(joints)), np.arange(len(joints))]
    return np.sum(d.min(axis=1) < own)


def swap_sides(pose, names):
    """Pose (..., J, 3) or person (..., J, 3) with the left and right joints of ``names`` exchanged."""
    out = pose.copy()
    for n in names:
        out[..., [J["l_" + n], J["r_" + n]], :] = pose[..., [J["r_" + n], J["l_" + n]], :]
    return out


# A grouping detector (OpenPose's PAFs broken by an occluder) reports one person as two 2D people in a view: the
# upper body as one, the hips and legs as another.
LEGS = [J[n] for n in ("mid_hip", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")]


def one_person_left_ankle_seen_by(views):
    """Ring cameras, one person standing at the origin, and their detections (grouped) with the left ankle hidden in
    every view but ``views`` (indices): returns cameras, world (1, J, 3), the ankle's joint index and the views."""
    cameras = ring_cameras()
    world = standing_people([(0.0, 0.0)])
    j = J["l_ankle"]
    hidden = np.ones((len(cameras), 1, NUM_JOINTS), bool) & (np.arange(NUM_JOINTS) == j)
    hidden[list(views)] = False
    return cameras, world, j, exact_detections(cameras, world, hidden)
