"""How synthetic 2D detections go wrong, the ways real bottom-up detectors do.

Works on the true projections of a scene's people in every view and returns what a detector would report:
keypoints (score 0 = not detected), false blobs, and a per-view blob width. Pixel magnitudes are in the
camera's own heatmap pixels (a quarter of its image, ``heatmaps.heatmap_size_for``), the unit of ``sigma``, so
that one setting means the same on a 360x288 and a 1920x1080 camera; with ``pixel_unit="image"`` (the
``realistic`` preset) the keypoint noise, outliers and double detections are instead stated in pixels of a
1920-wide image, scaled by each camera's width / 1920, as detector errors on real footage are quoted.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from ...skeleton import FLIP, J

# Joints of each limb, left then right: swapping one limb's sides swaps these pairs.
_LIMBS = (
    (("l_shoulder", "l_elbow", "l_wrist"), ("r_shoulder", "r_elbow", "r_wrist")),
    (("l_elbow", "l_wrist"), ("r_elbow", "r_wrist")),
    (("l_hip", "l_knee", "l_ankle"), ("r_hip", "r_knee", "r_ankle")),
    (("l_knee", "l_ankle"), ("r_knee", "r_ankle")),
)
# A nearer person hides a joint only if their body is this much (mm) closer to the camera.
_OCCLUSION_DEPTH_MARGIN = 150.0
# A person's own torso hides a limb joint this much (mm) behind it; the head hides the nose this much behind
# the neck (the person faces away).
_SELF_DEPTH_MARGIN = 100.0
_NOSE_DEPTH_MARGIN = 60.0
_TORSO = [J[n] for n in ("neck", "mid_hip", "l_shoulder", "r_shoulder", "l_hip", "r_hip")]
_LIMB_ENDS = [J[n] for n in ("l_elbow", "l_wrist", "r_elbow", "r_wrist", "l_knee", "l_ankle", "r_knee", "r_ankle")]


@dataclass(frozen=True)
class Corruption:
    """Probabilities (per joint, person or limb in one view) and magnitudes of detector failures."""

    score_range: tuple[float, float] = (0.3, 1.0)  # amplitude of a detected joint
    joint_dropout: float = 0.05  # a joint is not detected
    view_dropout: float = 0.03  # a person is not detected at all in a view
    occlusion: bool = True  # joints behind a nearer person's body box are dropped or weakened
    self_occlusion: bool = True  # ... and limbs behind the person's own torso, the nose of someone facing away
    occluded_drop: float = 0.6  # ... dropped with this probability, else their score is scaled by:
    occluded_weaken: tuple[float, float] = (0.1, 0.6)
    occluder_width: float = 0.7  # share of a body box's width that hides (a box's corners are mostly empty)
    false_random: float = 0.1  # expected false blobs per view and joint anywhere in the image
    false_on_person: float = 0.1  # ... and on some person's other joint (a wrist heatmap firing on an elbow)
    false_score_range: tuple[float, float] = (0.15, 0.7)
    swap_person: float = 0.03  # left and right of a whole person swapped in a view
    swap_limb: float = 0.03  # left and right of one limb (arm, forearm, leg, shin) swapped in a view
    pixel_noise: float = 0.6  # Gaussian std of keypoint positions, heatmap px
    outlier_rate: float = 0.02  # a keypoint lands far off ...
    outlier_noise: float = 6.0  # ... with this std, heatmap px
    sigma_range: tuple[float, float] = (1.5, 3.0)  # blob width per view, heatmap px
    # Failures of grouping detectors on crowded footage; all off by default, so ``default()`` draws as before.
    pixel_unit: Literal["heatmap", "image"] = "heatmap"  # unit of pixel_noise, outlier_noise, double_offset
    take_nearer: float = 0.0  # a joint hidden by a nearer person, or near that person's same joint in the ...
    confusion_radius: float = 0.0  # ... image (px, ``pixel_unit``), is reported at the nearer person's joint
    double_detection: float = 0.0  # a detected joint gets a second, ungrouped peak ...
    double_offset: tuple[float, float] = (5.0, 40.0)  # ... this far off (px, ``pixel_unit``) ...
    double_score: tuple[float, float] = (0.4, 0.9)  # ... at this share of its score
    lower_leg_dropout: float = 0.0  # per person and view: the ankles (half the time the knees too) are missed
    back_swap: float = 0.0  # a person seen from behind (nose farther than the neck) has left and right swapped
    # per person and view: a grouping detector reports the person as two 2D people, the upper body and the hips
    # and legs (OpenPose where an occluder breaks the part affinities); ``frame_detections`` makes the rows
    split_person: float = 0.0

    @classmethod
    def clean(cls) -> Corruption:
        """Perfect detections: every joint in view, at its projection, score 1, sigma 2."""
        return cls(
            score_range=(1.0, 1.0),
            joint_dropout=0.0,
            view_dropout=0.0,
            occlusion=False,
            self_occlusion=False,
            false_random=0.0,
            false_on_person=0.0,
            swap_person=0.0,
            swap_limb=0.0,
            pixel_noise=0.0,
            outlier_rate=0.0,
            sigma_range=(2.0, 2.0),
        )

    @classmethod
    def default(cls) -> Corruption:
        """Failures at rates like an OpenPose-style detector's on multi-person footage."""
        return cls()

    @classmethod
    def realistic(cls) -> Corruption:
        """Failures as grouping detectors make them on crowded real footage, in image pixels: a few px of
        noise at 1920x1080, heavy depth occlusion, hidden joints taken from the nearer person, double peaks,
        missed lower legs and left/right swaps of people seen from behind (the development sets' setting)."""
        return cls(
            occluder_width=0.8,
            swap_person=0.02,
            swap_limb=0.03,
            pixel_unit="image",
            pixel_noise=3.0,
            outlier_noise=25.0,
            take_nearer=0.3,
            confusion_radius=15.0,
            double_detection=0.05,
            lower_leg_dropout=0.08,
            back_swap=0.15,
        )


@dataclass(frozen=True)
class CorruptedDetections:
    """What the corrupted detector reports, in each camera's own image pixels.

    ``keypoints`` (V, P, J, 3) as (x, y, score), score 0 = not detected, grouped per true person as a
    grouping detector reports them; ``false_blobs`` (N, 5) as (view, joint, x, y, score), peaks that belong to
    no person (false blobs and double detections); ``sigma`` (V,) blob width in the camera's own heatmap
    pixels; ``hidden`` (V, P, J) whether the joint lies behind a nearer person or its own body, whether or not
    the corruption let that change the detection; ``taken`` (V, P, J) the keypoint was reported at another
    person's same joint (``take_nearer``), before any left/right swap; ``split`` (V, P) whether a grouping
    detector reports the person as two 2D people in the view (``split_person``; ``frame_detections``).
    """

    keypoints: np.ndarray  # (V, P, J, 3)
    false_blobs: np.ndarray  # (N, 5)
    sigma: np.ndarray  # (V,)
    hidden: np.ndarray  # (V, P, J) bool
    taken: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0), dtype=bool))  # (V, P, J) bool
    split: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))  # (V, P) ``split_person``


def hidden_joints(
    pixels: np.ndarray, depth: np.ndarray, in_view: np.ndarray, *, occluder_width: float = 0.7
) -> np.ndarray:
    """Joints (V, P, J) inside the (narrowed) box of the joints of another person nearer the camera.

    pixels (V, P, J, 2), depth (V, P, J) mm, in_view (V, P, J) bool.
    """
    # A person out of a view gets an empty box (lo = +inf, hi = -inf) and an infinite depth.
    u, v = pixels[..., 0], pixels[..., 1]
    lo_u, hi_u = np.where(in_view, u, np.inf).min(axis=2), np.where(in_view, u, -np.inf).max(axis=2)  # (V, Q)
    lo_v, hi_v = np.where(in_view, v, np.inf).min(axis=2), np.where(in_view, v, -np.inf).max(axis=2)
    count = in_view.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        body_depth = np.where(count > 0, np.where(in_view, depth, 0.0).sum(axis=2) / count, np.inf)  # (V, Q)
        mid, half = (lo_u + hi_u) / 2, (hi_u - lo_u) / 2 * occluder_width
    lo_u, hi_u = mid - half, mid + half
    pu, pv = pixels[..., 0, None], pixels[..., 1, None]  # (V, P, J, 1)
    inside = (pu >= lo_u[:, None, None]) & (pu <= hi_u[:, None, None])
    inside &= (pv >= lo_v[:, None, None]) & (pv <= hi_v[:, None, None])  # (V, P, J, Q)
    nearer = body_depth[:, None, None, :] + _OCCLUSION_DEPTH_MARGIN < depth[..., None]
    P = pixels.shape[1]
    other = ~np.eye(P, dtype=bool)[None, :, None, :]  # (1, P, 1, Q)
    return np.any(inside & nearer & other, axis=-1) & in_view


def nearer_person(
    pixels: np.ndarray,
    depth: np.ndarray,
    in_view: np.ndarray,
    *,
    occluder_width: float = 0.7,
    radius_px: np.ndarray | float = 0.0,
) -> np.ndarray:
    """(V, P, J) int: for each joint, the nearest other person (-1: none) whose body is nearer the camera and
    either hides it (inside that person's narrowed box, as ``hidden_joints``) or has the same joint in view
    within ``radius_px`` image px ((V,) or a scalar) of it. pixels (V, P, J, 2), depth (V, P, J) mm."""
    V, P, NJ = in_view.shape
    u, v = pixels[..., 0], pixels[..., 1]
    lo_u, hi_u = np.where(in_view, u, np.inf).min(axis=2), np.where(in_view, u, -np.inf).max(axis=2)  # (V, Q)
    lo_v, hi_v = np.where(in_view, v, np.inf).min(axis=2), np.where(in_view, v, -np.inf).max(axis=2)
    count = in_view.sum(axis=2)
    with np.errstate(invalid="ignore", divide="ignore"):
        body_depth = np.where(count > 0, np.where(in_view, depth, 0.0).sum(axis=2) / count, np.inf)  # (V, Q)
        mid, half = (lo_u + hi_u) / 2, (hi_u - lo_u) / 2 * occluder_width
    pu, pv = u[..., None], v[..., None]  # (V, P, J, 1)
    inside = (np.abs(pu - mid[:, None, None]) <= half[:, None, None]) & (pv >= lo_v[:, None, None])
    inside &= pv <= hi_v[:, None, None]  # (V, P, J, Q)
    gap = np.linalg.norm(pixels[:, :, None] - pixels[:, None], axis=-1).transpose(0, 1, 3, 2)  # (V, P, J, Q)
    radius = np.broadcast_to(np.asarray(radius_px, dtype=np.float64), (V,))[:, None, None, None]
    close = (gap <= radius) & in_view.transpose(0, 2, 1)[:, None]  # the other's same joint in view and close
    nearer = body_depth[:, None, None, :] + _OCCLUSION_DEPTH_MARGIN < depth[..., None]
    other = ~np.eye(P, dtype=bool)[None, :, None, :]
    ok = (inside | close) & nearer & other & in_view[..., None]
    by_depth = np.where(ok, body_depth[:, None, None, :], np.inf)
    return np.where(ok.any(axis=-1), by_depth.argmin(axis=-1), -1)


def self_hidden_joints(pixels: np.ndarray, depth: np.ndarray, in_view: np.ndarray) -> np.ndarray:
    """Joints (V, P, J) hidden by their own body: elbows, wrists, knees and ankles inside the box of the torso
    joints and behind them, and the nose behind the neck.

    pixels (V, P, J, 2), depth (V, P, J) mm, in_view (V, P, J) bool.
    """
    torso = pixels[:, :, _TORSO]  # (V, P, 6, 2)
    lo, hi = torso.min(axis=2), torso.max(axis=2)  # (V, P, 2)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * np.array([0.8, 1.0])  # the torso is narrower than its box
    limbs = pixels[:, :, _LIMB_ENDS]  # (V, P, 8, 2)
    inside = np.all(np.abs(limbs - mid[:, :, None]) <= half[:, :, None], axis=-1)  # (V, P, 8)
    behind = depth[:, :, _LIMB_ENDS] > depth[:, :, _TORSO].mean(axis=2, keepdims=True) + _SELF_DEPTH_MARGIN
    hidden = np.zeros(in_view.shape, dtype=bool)
    hidden[:, :, _LIMB_ENDS] = inside & behind
    hidden[:, :, J["nose"]] = depth[:, :, J["nose"]] > depth[:, :, J["neck"]] + _NOSE_DEPTH_MARGIN
    return hidden & in_view


def corrupt(
    rng: np.random.Generator,
    corruption: Corruption,
    pixels: np.ndarray,
    depth: np.ndarray,
    in_view: np.ndarray,
    *,
    image_sizes: np.ndarray,
    heatmap_scale: np.ndarray,
) -> CorruptedDetections:
    """Detections of people whose true projections are ``pixels`` (V, P, J, 2) in image px, ``depth``
    (V, P, J) mm, ``in_view`` (V, P, J). ``image_sizes`` (V, 2) W, H; ``heatmap_scale`` (V, 2) image px per
    heatmap px."""
    c = corruption
    V, P, NJ = in_view.shape
    by_others = np.zeros(in_view.shape, dtype=bool)
    if P > 1:
        by_others = hidden_joints(pixels, depth, in_view, occluder_width=c.occluder_width)
    by_self = self_hidden_joints(pixels, depth, in_view)
    # Scores: a per-person level in each view, varied per joint.
    lo, hi = c.score_range
    score = 0.5 * (rng.uniform(lo, hi, (V, P, 1)) + rng.uniform(lo, hi, (V, P, NJ)))
    score = np.where(in_view, score, 0.0)
    effective = (by_others & c.occlusion) | (by_self & c.self_occlusion)
    if effective.any():
        drop = rng.random((V, P, NJ)) < c.occluded_drop
        weaken = rng.uniform(*c.occluded_weaken, (V, P, NJ))
        score = np.where(effective, np.where(drop, 0.0, score * weaken), score)
    if c.joint_dropout > 0:
        score = np.where(rng.random((V, P, NJ)) < c.joint_dropout, 0.0, score)
    if c.view_dropout > 0:
        score = np.where(rng.random((V, P, 1)) < c.view_dropout, 0.0, score)
    # Image px per unit of the pixel magnitudes, per view and axis.
    image_unit = np.repeat(image_sizes[:, :1] / 1920.0, 2, axis=1)  # (V, 2)
    unit = image_unit if c.pixel_unit == "image" else heatmap_scale
    if c.lower_leg_dropout > 0:
        legs = rng.random((V, P, 1)) < c.lower_leg_dropout
        knees_too = rng.random((V, P, 1)) < 0.5
        for side in ("l", "r"):
            score[..., J[f"{side}_ankle"]] = np.where(legs[..., 0], 0.0, score[..., J[f"{side}_ankle"]])
            score[..., J[f"{side}_knee"]] = np.where((legs & knees_too)[..., 0], 0.0, score[..., J[f"{side}_knee"]])
    taken = np.zeros(in_view.shape, dtype=bool)
    source = pixels
    if c.take_nearer > 0 and P > 1:
        # A grouping detector hands the hidden joint the occluder's blob: its place and about its strength.
        q = nearer_person(
            pixels, depth, in_view, occluder_width=c.occluder_width, radius_px=c.confusion_radius * unit[:, 0]
        )
        taken = (q >= 0) & (rng.random((V, P, NJ)) < c.take_nearer)
        qi = np.maximum(q, 0)
        joint = np.arange(NJ)[None, None]
        view = np.arange(V)[:, None, None]
        from_q = pixels[view, qi, joint]  # (V, P, J, 2)
        taken &= score[view, qi, joint] > 0
        source = np.where(taken[..., None], from_q, pixels)
        score = np.where(taken, score[view, qi, joint], score)
    # Swaps relabel joints: channel j shows what sits at joint perm[j].
    perm = np.broadcast_to(np.arange(NJ), (V, P, NJ)).copy()
    if c.swap_limb > 0:
        for left, right in _LIMBS:
            li, ri = [J[n] for n in left], [J[n] for n in right]
            m = rng.random((V, P, 1)) < c.swap_limb
            a, b = perm[..., li].copy(), perm[..., ri].copy()
            perm[..., li] = np.where(m, b, a)
            perm[..., ri] = np.where(m, a, b)
    if c.swap_person > 0:
        m = rng.random((V, P, 1)) < c.swap_person
        perm = np.where(m, np.take_along_axis(perm, np.broadcast_to(np.array(FLIP), perm.shape), axis=2), perm)
    if c.back_swap > 0:
        from_behind = depth[:, :, J["nose"]] > depth[:, :, J["neck"]]  # (V, P): the person faces away
        m = (from_behind & (rng.random((V, P)) < c.back_swap))[..., None]
        perm = np.where(m, np.take_along_axis(perm, np.broadcast_to(np.array(FLIP), perm.shape), axis=2), perm)
    xy = np.take_along_axis(source, perm[..., None], axis=2)  # (V, P, J, 2)
    score = np.take_along_axis(score, perm, axis=2)
    scale = unit[:, None, None, :]  # (V, 1, 1, 2) image px per unit of the pixel magnitudes
    if c.pixel_noise > 0:
        xy = xy + rng.normal(0, c.pixel_noise, xy.shape) * scale
    if c.outlier_rate > 0:
        out = rng.random((V, P, NJ, 1)) < c.outlier_rate
        xy = xy + np.where(out, rng.normal(0, c.outlier_noise, xy.shape), 0.0) * scale
    keypoints = np.concatenate([xy, score[..., None]], axis=-1)
    false_blobs = _false_blobs(rng, c, pixels, in_view, image_sizes=image_sizes, heatmap_scale=heatmap_scale)
    sigma = np.asarray(rng.uniform(*c.sigma_range, V))
    if c.double_detection > 0:
        false_blobs = np.concatenate([false_blobs, _doubles(rng, c, keypoints, unit)], axis=0)
    hidden = by_others | by_self
    # Drawn last and only when asked for, so that the other failures draw as they did without it.
    split = rng.random((V, P)) < c.split_person if c.split_person > 0 else np.zeros((V, P), dtype=bool)
    return CorruptedDetections(
        keypoints=keypoints, false_blobs=false_blobs, sigma=sigma, hidden=hidden, taken=taken, split=split
    )


def _doubles(rng: np.random.Generator, c: Corruption, keypoints: np.ndarray, unit: np.ndarray) -> np.ndarray:
    """(N, 5) second peaks beside detected keypoints (V, P, J, 3), ``double_offset`` units away."""
    view, person, joint = np.nonzero((keypoints[..., 2] > 0) & (rng.random(keypoints.shape[:3]) < c.double_detection))
    angle = rng.uniform(0, 2 * np.pi, view.size)
    offset = rng.uniform(*c.double_offset, view.size)[:, None] * np.column_stack([np.cos(angle), np.sin(angle)])
    xy = keypoints[view, person, joint, :2] + offset * unit[view]
    score = keypoints[view, person, joint, 2] * rng.uniform(*c.double_score, view.size)
    return np.column_stack([view, joint, xy, score])


def _false_blobs(rng, c: Corruption, pixels, in_view, *, image_sizes, heatmap_scale) -> np.ndarray:
    """(N, 5) false blobs as (view, joint, x, y, score): uniform in the image, or on some person's joint."""
    V, P, NJ = in_view.shape
    rows = []
    if c.false_random > 0:
        count = rng.poisson(c.false_random, (V, NJ))
        view, joint = np.nonzero(count)
        view, joint = np.repeat(view, count[view, joint]), np.repeat(joint, count[view, joint])
        xy = rng.random((view.size, 2)) * image_sizes[view] - 0.5
        rows.append(np.column_stack([view, joint, xy]))
    if c.false_on_person > 0 and P > 0:
        count = rng.poisson(c.false_on_person, (V, NJ))
        view, joint = np.nonzero(count)
        view, joint = np.repeat(view, count[view, joint]), np.repeat(joint, count[view, joint])
        person = rng.integers(P, size=view.size)
        source = rng.integers(NJ, size=view.size)  # another joint of someone, often a neighbour in reality
        ok = in_view[view, person, source] & (source != joint)
        xy = pixels[view, person, source] + rng.normal(0, 1.0, (view.size, 2)) * heatmap_scale[view]
        rows.append(np.column_stack([view, joint, xy])[ok])
    if not rows:
        return np.zeros((0, 5))
    blobs = np.concatenate(rows, axis=0)
    return np.column_stack([blobs, rng.uniform(*c.false_score_range, len(blobs))])
