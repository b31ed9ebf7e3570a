"""Synthetic multi-view scenes: people placed in a capture space, projected, detected with failures, rendered.

All views of a scene share one heatmap size (w, h), ``heatmap_size_for`` of the first camera's image, so they
stack into one (V, J, h, w) tensor; sampling goes through ``camera.normalized_pixels``, which does not depend
on the heatmap's resolution. A blob's width is set per camera so that it is ``sigma`` pixels of that camera's
own quarter-resolution heatmap (anisotropic in the shared heatmap when the aspect ratios differ).

Every scene also carries its corrupted detections as a grouping detector would report them
(``Scene.detections``); with ``render="detections"`` its heatmaps are those detections rendered as
``voxeltrack run`` renders a detections session (``heatmaps.frame_heatmaps``), so a development set measures
what a user's run would see.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
import torch

from ...camera import Camera, project, to_heatmap_pixels
from ...heatmaps import frame_heatmaps, heatmap_size_for, render_blobs
from ...io.detections import FrameDetections
from ...skeleton import BONES, NUM_JOINTS, ROOT, J
from ...volume import Space
from .bodies import sample_poses
from .cameras import RigArrays
from .corruption import Corruption, corrupt

_BONE_A = np.array([a for a, _ in BONES])
_BONE_B = np.array([b for _, b in BONES])


@dataclass(frozen=True)
class Scene:
    """One synthetic frame. ``poses`` (P, 15, 3) world mm; ``heatmaps`` (V, 15, h, w) in [0, 1], float32;
    ``pixels`` (V, P, 15, 2) the true projections in each camera's image pixels; ``in_view`` (V, P, 15) in
    front of the camera and inside its image; ``visible`` (V, P, 15) in view and not hidden behind a nearer
    person or the person's own body (``corruption.hidden_joints``, ``self_hidden_joints``); ``detections``
    one ``FrameDetections`` per view in the camera's own image pixels: ``people`` the corrupted keypoints of
    each true person the view detects (at least one joint scored; grouping errors included), ``candidates``
    the peaks of no person (false blobs, double detections); ``taken`` (V, P, 15) a keypoint reported at
    another person's joint; ``row_person`` the true person behind each row (rows come in a random order per
    view, as a detector's do, so that no method can pair people across views by their order)."""

    poses: np.ndarray  # (P, J, 3) world mm
    heatmaps: torch.Tensor  # (V, J, h, w)
    cameras: tuple[Camera, ...]
    space: Space
    pixels: np.ndarray  # (V, P, J, 2)
    visible: np.ndarray  # (V, P, J) bool
    in_view: np.ndarray  # (V, P, J) bool
    detections: tuple[FrameDetections, ...] = ()
    taken: np.ndarray | None = None  # (V, P, J) bool
    row_person: tuple[np.ndarray, ...] = ()  # per view (P_det,) int: the true person of each people row


@dataclass(frozen=True)
class Placement:
    """Where people may stand. Distances in mm, along the floor unless stated."""

    wall_margin: float = 1000.0  # roots at least this far from the space's walls
    close_pair_rate: float = 0.3  # chance that a person is put next to someone already placed ...
    close_range: tuple[float, float] = (400.0, 1000.0)  # ... at a root distance in this range
    min_root_distance: float = 400.0
    min_gap: float = 150.0  # between any joints or bone midpoints of two people, 3D: no interpenetration
    min_views: int = 2  # the root must be seen by this many cameras
    attempts: int = 30
    face_partner: float = 0.0  # chance that a person put next to someone turns to face them (+-20 degrees)

    @classmethod
    def close_groups(cls) -> Placement:
        """Groups of people 0.4-1.2 m apart, most facing a neighbour (talking, handing over, reaching
        across), the rest passing by in any heading."""
        return cls(close_pair_rate=1.0, close_range=(400.0, 1200.0), face_partner=0.6, min_gap=120.0)


def _body_points(pose: np.ndarray) -> np.ndarray:
    """Joints and bone midpoints (15 + 14, 3) that stand for a body in collision tests."""
    return np.concatenate([pose, 0.5 * (pose[_BONE_A] + pose[_BONE_B])], axis=0)


def place_people(
    rng: np.random.Generator,
    poses_local: np.ndarray,
    space: Space,
    *,
    floor_z: float,
    rig: RigArrays | None = None,
    placement: Placement = Placement(),  # noqa: B008 (frozen, so sharing the default is safe)
) -> np.ndarray:
    """Put root-centred poses (P, J, 3) (z up, feet on z = 0) on the floor (space-frame z = ``floor_z``) of
    ``space`` without interpenetration; returns world poses (P', J, 3), P' <= P when someone did not fit."""
    half = space.size[:2] / 2 - placement.wall_margin
    half = np.maximum(half, 0.1 * space.size[:2])  # small spaces: keep a sliver to stand in
    placed: list[np.ndarray] = []  # space frame
    clouds: list[np.ndarray] = []
    roots: list[np.ndarray] = []
    for pose in poses_local:
        n = placement.attempts
        xy = rng.uniform(-half, half, (n, 2))  # (n, 2) candidates, tried in order
        if roots and placement.close_pair_rate > 0:
            near = rng.random(n) < placement.close_pair_rate
            partner = np.stack(roots)[rng.integers(len(roots), size=n), :2]
            angle = rng.uniform(0, 2 * np.pi, n)
            d = rng.uniform(*placement.close_range, n)
            xy = np.where(near[:, None], partner + d[:, None] * np.stack([np.cos(angle), np.sin(angle)], 1), xy)
        turn = np.zeros(n)  # degrees about the vertical through the root
        if roots and placement.close_pair_rate > 0 and placement.face_partner > 0:
            face = near & (rng.random(n) < placement.face_partner)
            to_partner = np.degrees(np.arctan2(partner[:, 1] - xy[:, 1], partner[:, 0] - xy[:, 0]))
            turn = np.where(face, to_partner + rng.normal(0, 20, n) - _heading(pose), 0.0)
        ok = np.all(np.abs(xy) <= half, axis=1)
        if roots:
            gaps = np.linalg.norm(xy[:, None] - np.stack(roots)[None, :, :2], axis=-1)  # (n, placed)
            ok &= np.all(gaps >= placement.min_root_distance, axis=1)
        if rig is not None and placement.min_views > 0:
            # Projecting costs more than the other checks: only the first few candidates that passed them.
            tried = np.flatnonzero(ok)[:8]
            ok[:] = False
            root = np.column_stack([xy[tried], np.full(tried.size, floor_z + pose[ROOT, 2])])  # (k, 3)
            _, _, seen = rig.project(space.space_to_world(root))
            ok[tried] = seen.sum(axis=0) >= placement.min_views
        offset = np.array([0.0, 0.0, floor_z])
        for i in np.flatnonzero(ok):
            turned = _turned(pose, turn[i])
            moved = _body_points(turned) + offset + np.array([xy[i, 0], xy[i, 1], 0.0])
            if clouds:
                others = np.concatenate(clouds, axis=0)
                if np.min(np.linalg.norm(moved[:, None] - others[None], axis=-1)) < placement.min_gap:
                    continue
            placed.append(turned + offset + np.array([xy[i, 0], xy[i, 1], 0.0]))
            clouds.append(moved)
            roots.append(placed[-1][ROOT])
            break
    if not placed:
        return np.zeros((0, NUM_JOINTS, 3))
    return space.space_to_world(np.stack(placed))


def _heading(pose: np.ndarray) -> float:
    """Degrees of a root-centred pose's forward direction (its left hip -> right hip turned by -90 degrees)."""
    left = pose[J["l_hip"], :2] - pose[J["r_hip"], :2]
    return float(np.degrees(np.arctan2(-left[0], left[1])))


def _turned(pose: np.ndarray, degrees: float) -> np.ndarray:
    """A root-centred pose (J, 3) turned about the vertical through x = y = 0."""
    if degrees == 0.0:
        return pose
    a = np.radians(degrees)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    return pose @ R.T


def default_floor_z(space: Space) -> float:
    """Space-frame height of the floor: where the world origin lies (the floors of Shelf, Campus, Panoptic and
    ``rigs.floor_space`` pass through it), clipped into the space."""
    z = float(space.world_to_space(np.zeros(3))[2])
    return float(np.clip(z, -space.size[2] / 2, space.size[2] / 2))


def make_scene(
    rng: np.random.Generator,
    cameras: Sequence[Camera],
    space: Space,
    *,
    num_people: int,
    corruption: Corruption,
    poses: np.ndarray | None = None,
    floor_z: float | None = None,
    placement: Placement = Placement(),  # noqa: B008
    rig: RigArrays | None = None,
    render: Literal["blobs", "detections"] = "blobs",
) -> Scene:
    """A random frame of ``num_people`` people in ``space`` seen by ``cameras``.

    ``poses``: root-centred poses (>= num_people, 15, 3) from ``sample_poses`` to use instead of sampling
    (draw them in bulk: sampling a few at a time costs about a tenth of the scene). ``rig``:
    ``RigArrays.of(cameras)``, passed to save restacking it every scene. The corruption's ``sigma_range`` sets
    the blob widths, in each camera's own heatmap pixels. ``render="detections"``: the heatmaps are
    ``frame_heatmaps`` of ``Scene.detections`` at the common size of all views (what ``voxeltrack run`` builds
    from a detections session; the corruption's ``sigma_range`` is then not used).
    """
    cameras = tuple(cameras)
    if not cameras:
        raise ValueError("a scene needs at least one camera")
    if poses is None:
        poses = sample_poses(rng, num_people)
    elif len(poses) < num_people:
        raise ValueError(f"{len(poses)} poses given for a scene of {num_people} people")
    rig = RigArrays.of(cameras) if rig is None else rig
    floor = default_floor_z(space) if floor_z is None else float(floor_z)
    world = place_people(rng, np.asarray(poses[:num_people]), space, floor_z=floor, rig=rig, placement=placement)
    P = world.shape[0]
    points = torch.from_numpy(world)
    projected = [project(cam, points) for cam in cameras]
    pixels = torch.stack([p for p, _ in projected]).numpy()  # (V, P, J, 2)
    depth = torch.stack([d for _, d in projected]).numpy()  # (V, P, J)
    _, _, in_view = rig.project(world.reshape(-1, 3))
    in_view = in_view.reshape(len(cameras), P, NUM_JOINTS)

    w, h = heatmap_size_for(cameras[0].image_size)
    image_sizes = rig.image_size  # (V, 2)
    own = np.array([heatmap_size_for(c.image_size) for c in cameras], dtype=np.float64)  # (V, 2)
    detections = corrupt(
        rng, corruption, pixels, depth, in_view, image_sizes=image_sizes, heatmap_scale=image_sizes / own
    )
    # Shared-heatmap pixels per own-heatmap pixel, per view and axis.
    sigma_xy = detections.sigma[:, None] * (np.array([w, h]) / own)  # (V, 2)

    kp = detections.keypoints  # (V, P, J, 3)
    V = len(cameras)
    # A child stream orders the rows, leaving the scene's own draws (and the older sets' numbers) as they were.
    views, row_person = frame_detections(rng.spawn(1)[0], kp, detections.false_blobs, V, detections.split)
    if render == "detections":
        common = (int(own[:, 0].max()), int(own[:, 1].max()))
        return Scene(
            poses=world,
            heatmaps=frame_heatmaps(cameras, views, common),
            cameras=cameras,
            space=space,
            pixels=pixels,
            visible=in_view & ~detections.hidden,
            in_view=in_view,
            detections=views,
            taken=detections.taken,
            row_person=row_person,
        )
    blobs_xy = [to_heatmap_pixels(kp[v, ..., :2].reshape(-1, 2), cameras[v].image_size, (w, h)) for v in range(V)]
    channels = [np.full(P * NUM_JOINTS, v * NUM_JOINTS) + np.tile(np.arange(NUM_JOINTS), P) for v in range(V)]
    widths = [np.broadcast_to(sigma_xy[v], (P * NUM_JOINTS, 2)) for v in range(V)]
    scores = [kp[v, ..., 2].reshape(-1) for v in range(V)]
    fb = detections.false_blobs
    if len(fb):
        view = fb[:, 0].astype(np.int64)
        for v in np.unique(view):
            sel = fb[view == v]
            blobs_xy.append(to_heatmap_pixels(sel[:, 2:4], cameras[v].image_size, (w, h)))
            channels.append(v * NUM_JOINTS + sel[:, 1].astype(np.int64))
            widths.append(np.broadcast_to(sigma_xy[v], (len(sel), 2)))
            scores.append(sel[:, 4])
    heatmaps = render_blobs(
        torch.from_numpy(np.concatenate(blobs_xy).astype(np.float32)),
        torch.from_numpy(np.concatenate(scores).astype(np.float32)),
        torch.from_numpy(np.concatenate(channels)),
        num_channels=V * NUM_JOINTS,
        heatmap_size=(w, h),
        sigma=torch.from_numpy(np.concatenate(widths).astype(np.float32)),
    ).view(V, NUM_JOINTS, h, w)
    return Scene(
        poses=world,
        heatmaps=heatmaps,
        cameras=cameras,
        space=space,
        pixels=pixels,
        visible=in_view & ~detections.hidden,
        in_view=in_view,
        detections=views,
        taken=detections.taken,
        row_person=row_person,
    )


# The rows a split person's hips and legs go to (``frame_detections``); the rest stay with the upper body.
_LEGS = np.array([J[n] for n in ("mid_hip", "l_hip", "r_hip", "l_knee", "r_knee", "l_ankle", "r_ankle")])


def frame_detections(
    rng: np.random.Generator,
    keypoints: np.ndarray,
    false_blobs: np.ndarray,
    num_views: int,
    split: np.ndarray | None = None,
) -> tuple[tuple[FrameDetections, ...], tuple[np.ndarray, ...]]:
    """Per view: a row for every person with a scored joint, in a random order, and the false blobs as
    candidates per joint; and the true person of each row. ``split`` (V, P): persons reported as two rows,
    the upper body and the hips and legs (``Corruption.split_person``), each row's true person the same."""
    view = false_blobs[:, 0].astype(np.int64)
    joint = false_blobs[:, 1].astype(np.int64)
    out, owners = [], []
    for v in range(num_views):
        rows = keypoints[v].astype(np.float64)
        person = np.arange(len(rows))
        if split is not None and split[v].any():
            legs = np.zeros_like(rows[split[v]])
            legs[:, _LEGS] = rows[split[v]][:, _LEGS]
            upper = rows[split[v]]
            upper[:, _LEGS, 2] = 0.0
            rows[split[v]] = upper
            rows, person = np.concatenate([rows, legs]), np.concatenate([person, np.flatnonzero(split[v])])
        detected = np.flatnonzero((rows[:, :, 2] > 0).any(axis=1))
        detected = detected[rng.permutation(len(detected))]
        candidates = [false_blobs[(view == v) & (joint == j), 2:5] for j in range(NUM_JOINTS)]
        out.append(FrameDetections(people=rows[detected], candidates=candidates))
        owners.append(person[detected])
    return tuple(out), tuple(owners)
