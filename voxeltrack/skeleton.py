"""Joint sets, bones and conversions between 2D detector layouts and the paper's 15 joints.

The project's joint set is the paper's (CMU Panoptic's 15 body joints, in this order); every 3D pose, heatmap
channel and tracks.json file uses it. Detector layouts are converted on load: a target joint that the layout
lacks (the neck of COCO-17, the mid-hip of COCO-17/18) is the mean of its sources, scored by their minimum.
"""

from __future__ import annotations

import numpy as np

JOINTS: tuple[str, ...] = (
    "neck",
    "nose",
    "mid_hip",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "r_hip",
    "r_knee",
    "r_ankle",
)
NUM_JOINTS = len(JOINTS)
J = {name: i for i, name in enumerate(JOINTS)}
ROOT = J["mid_hip"]

BONES: tuple[tuple[int, int], ...] = tuple(
    (J[a], J[b])
    for a, b in (
        ("neck", "nose"),
        ("neck", "mid_hip"),
        ("neck", "l_shoulder"),
        ("l_shoulder", "l_elbow"),
        ("l_elbow", "l_wrist"),
        ("neck", "r_shoulder"),
        ("r_shoulder", "r_elbow"),
        ("r_elbow", "r_wrist"),
        ("mid_hip", "l_hip"),
        ("l_hip", "l_knee"),
        ("l_knee", "l_ankle"),
        ("mid_hip", "r_hip"),
        ("r_hip", "r_knee"),
        ("r_knee", "r_ankle"),
    )
)
# The two ends of every bone of ``BONES``, as index arrays: (B,) parents, (B,) children.
BONE_ENDS = (np.array([a for a, _ in BONES]), np.array([b for _, b in BONES]))

# Index permutation that mirrors a pose left <-> right (used for flips and for simulated left/right swaps).
FLIP: tuple[int, ...] = tuple(
    J[name.replace("l_", "r_", 1)]
    if name.startswith("l_")
    else J[name.replace("r_", "l_", 1)]
    if name.startswith("r_")
    else J[name]
    for name in JOINTS
)

LAYOUT_JOINTS: dict[str, tuple[str, ...]] = {
    "panoptic15": JOINTS,
    "coco17": (
        "nose",
        "l_eye",
        "r_eye",
        "l_ear",
        "r_ear",
        "l_shoulder",
        "r_shoulder",
        "l_elbow",
        "r_elbow",
        "l_wrist",
        "r_wrist",
        "l_hip",
        "r_hip",
        "l_knee",
        "r_knee",
        "l_ankle",
        "r_ankle",
    ),
    "coco18": (
        "nose",
        "neck",
        "r_shoulder",
        "r_elbow",
        "r_wrist",
        "l_shoulder",
        "l_elbow",
        "l_wrist",
        "r_hip",
        "r_knee",
        "r_ankle",
        "l_hip",
        "l_knee",
        "l_ankle",
        "r_eye",
        "l_eye",
        "r_ear",
        "l_ear",
    ),
    "body25": (
        "nose",
        "neck",
        "r_shoulder",
        "r_elbow",
        "r_wrist",
        "l_shoulder",
        "l_elbow",
        "l_wrist",
        "mid_hip",
        "r_hip",
        "r_knee",
        "r_ankle",
        "l_hip",
        "l_knee",
        "l_ankle",
        "r_eye",
        "l_eye",
        "r_ear",
        "l_ear",
        "l_big_toe",
        "l_small_toe",
        "l_heel",
        "r_big_toe",
        "r_small_toe",
        "r_heel",
    ),
}
LAYOUTS = tuple(LAYOUT_JOINTS)

# Joints a layout may lack, and what stands in for them.
_DERIVED = {"neck": ("l_shoulder", "r_shoulder"), "mid_hip": ("l_hip", "r_hip")}
assert all(len(s) == 2 for s in _DERIVED.values()), "convert_keypoints averages a joint's first and last source"


def layout_sources(layout: str) -> tuple[tuple[int, ...], ...]:
    """For each of the 15 joints, the indices in ``layout`` whose mean gives it."""
    if layout not in LAYOUT_JOINTS:
        raise ValueError(f"unknown joint layout {layout!r}; valid layouts: {', '.join(LAYOUTS)}")
    names = LAYOUT_JOINTS[layout]
    index = {n: i for i, n in enumerate(names)}
    sources: list[tuple[int, ...]] = []
    for joint in JOINTS:
        if joint in index:
            sources.append((index[joint],))
        else:
            sources.append(tuple(index[s] for s in _DERIVED[joint]))
    return tuple(sources)


def convert_keypoints(keypoints: np.ndarray, layout: str) -> np.ndarray:
    """Keypoints (..., K, 3) as (x, y, score) in ``layout`` -> (..., 15, 3) in the paper's joint set.

    A derived joint is scored by the minimum of its sources, so it is 'not detected' (0) when any source is.
    """
    keypoints = np.asarray(keypoints, dtype=np.float64)
    sources = layout_sources(layout)
    expected = len(LAYOUT_JOINTS[layout])
    if keypoints.shape[-2] != expected:
        raise ValueError(f"layout {layout!r} has {expected} joints, got {keypoints.shape[-2]}")
    # Every joint has one or two sources (``_DERIVED``): its first and last. Gathered for all joints at once:
    # a loop over the joints cost a few ms a frame of a session's detections on load.
    first = [src[0] for src in sources]
    last = [src[-1] for src in sources]
    a, b = keypoints[..., first, :], keypoints[..., last, :]
    out = np.empty((*keypoints.shape[:-2], NUM_JOINTS, 3))
    # The mean as numpy's ``mean`` computes it, (0 + a + b) / 2 (its sum starts from 0, so a -0.0 comes out
    # 0.0); for one source that is a itself exactly (doubling and halving are exact in floating point).
    out[..., :2] = (0.0 + a[..., :2] + b[..., :2]) / 2
    out[..., 2] = np.minimum(a[..., 2], b[..., 2])
    return out


def convert_candidates(candidates: list[list[list[float]]], layout: str) -> list[np.ndarray]:
    """Ungrouped peaks, one list of (x, y, score) per joint of ``layout`` -> one (N, 3) array per joint of 15.

    A derived joint of ungrouped peaks cannot be averaged (nothing says which peaks belong together), so it takes
    the peaks of all its sources, which is what a heatmap of that joint would roughly show.
    """
    sources = layout_sources(layout)
    expected = len(LAYOUT_JOINTS[layout])
    if len(candidates) != expected:
        raise ValueError(f"layout {layout!r} has {expected} joints, got {len(candidates)} candidate lists")
    per_joint = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in candidates]
    return [np.concatenate([per_joint[s] for s in src], axis=0) for src in sources]


# Plausible bone lengths (mm) of adults, generous at both ends: wider than the synthetic bodies' ranges and
# the adult 1st-99th percentiles, so only an estimate that took someone else's joint or a wild ray leaves them.
BONE_RANGE_MM = {
    ("neck", "nose"): (60.0, 350.0),
    ("neck", "mid_hip"): (300.0, 800.0),
    ("neck", "l_shoulder"): (80.0, 300.0),
    ("l_shoulder", "l_elbow"): (170.0, 420.0),
    ("l_elbow", "l_wrist"): (150.0, 380.0),
    ("neck", "r_shoulder"): (80.0, 300.0),
    ("r_shoulder", "r_elbow"): (170.0, 420.0),
    ("r_elbow", "r_wrist"): (150.0, 380.0),
    ("mid_hip", "l_hip"): (50.0, 220.0),
    ("l_hip", "l_knee"): (280.0, 600.0),
    ("l_knee", "l_ankle"): (270.0, 580.0),
    ("mid_hip", "r_hip"): (50.0, 220.0),
    ("r_hip", "r_knee"): (280.0, 600.0),
    ("r_knee", "r_ankle"): (270.0, 580.0),
}
assert [(J[a], J[b]) for a, b in BONE_RANGE_MM] == list(BONES), "bone ranges must follow BONES"
# (low, high) per bone of ``BONES``, in its order.
BONE_LIMITS_MM = (
    np.array([BONE_RANGE_MM[(a, b)][0] for a, b in BONE_RANGE_MM]),
    np.array([BONE_RANGE_MM[(a, b)][1] for a, b in BONE_RANGE_MM]),
)

# A joint's least distance (mm) to its other side's, where the body holds the two apart: of 20000 sampled poses
# none had its shoulders under 204 mm apart. 0: no such bound (the arms' ends meet; the knees and ankles, never under
# 144 mm apart, were measured worse with one, the hips too; the central joints have no pair).
MIRROR_APART_MM = np.array([100.0 if name.endswith("_shoulder") else 0.0 for name in JOINTS])


def plausible_bones(poses: np.ndarray) -> np.ndarray:
    """(..., len(BONES)) whether each bone of poses (..., 15, 3) mm lies within ``BONE_RANGE_MM``."""
    lengths = bone_lengths(poses)
    return (lengths >= BONE_LIMITS_MM[0]) & (lengths <= BONE_LIMITS_MM[1])


def bone_lengths(poses: np.ndarray) -> np.ndarray:
    """Bone lengths (..., len(BONES)) of poses (..., 15, 3)."""
    a, b = BONE_ENDS
    return np.linalg.norm(poses[..., a, :] - poses[..., b, :], axis=-1)
