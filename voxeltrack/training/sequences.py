"""Synthetic multi-frame scenes for tracking: people walking, crossing, meeting, leaving and coming back.

World frame: z up, floor at z = 0, mm; the capture space is the square ``|x|, |y| <= space_mm / 2``. People
steer towards waypoints with a turn-rate limit and a jittered speed (a smooth random walk), swerving round
each other and never closer than shoulder distance; at a waypoint they pick the next behaviour: walk
elsewhere, meet someone (both walk to spots side by side and stand there), or step just outside the space and
come back within a second. Who is inside the space is the ground truth; the estimator sees only them.

What the tracker gets imitates an estimator: every joint with Gaussian noise, people missed now and then (more
often, and for runs of frames, when hidden in most views), and short-lived ghost poses between neighbours, which
sample whatever Re-ID feature lies at their root. Appearance: each person has a
unit Re-ID vector, all sharing a common component (similar-ish people); per view, the feature map paints each
person's rough silhouette (capsules around the projected bones) with that vector plus noise, far to near, so a
nearer person really overwrites a hidden one and the hidden one's sampled feature is corrupted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera, look_at, project_views
from ..occlusion import occlusion
from ..poses import Poses3D
from ..skeleton import BONE_ENDS, BONES, JOINTS, NUM_JOINTS, J

_sample_poses: Callable[..., np.ndarray] | None
try:  # the body model of the training data, when present; a rigid template otherwise
    from .synthetic import sample_poses as _sample_poses
except ImportError:  # pragma: no cover - depends on the checkout
    _sample_poses = None


@dataclass(frozen=True)
class SequenceConfig:
    """A synthetic tracking sequence. Distances mm, speeds mm/s, rates per person and frame."""

    num_people: int = 10
    num_frames: int = 500
    fps: float = 25.0
    space_mm: float = 10000.0
    speed_mm_s: tuple[float, float] = (900.0, 1600.0)  # each person's preferred walking speed
    meet_probability: float = 0.35  # at a waypoint: go and stand next to someone
    meet_seconds: tuple[float, float] = (1.5, 4.0)
    exit_probability: float = 0.15  # at a waypoint: step just outside the space and come back
    exit_depth_mm: tuple[float, float] = (150.0, 400.0)  # how far beyond the border (absence under ~1 s)
    # Cameras: a ring around the space, low enough that people often hide each other.
    num_cameras: int = 5
    camera_radius_mm: float = 7000.0
    camera_height_mm: float = 2000.0
    focal_px: float = 450.0
    image_size: tuple[int, int] = (1032, 776)
    # The estimator.
    joint_noise_mm: float = 10.0  # per axis, so ~16 mm mean joint error
    miss_rate: float = 0.005
    hidden_miss_rate: float = 0.15  # extra miss probability when fewer than two views see half of the person
    hidden_miss_persist: float = 0.7  # a missed person still hidden stays missed next frame with this probability
    ghost_rate: float = 0.01  # per frame: a ghost pose appears between two people, for 1-4 frames
    # Appearance.
    feature_dim: int = 64
    appearance_similarity: float = 0.7  # expected cosine between two people's Re-ID vectors: similar clothes
    feature_noise: float = 0.2  # per component and feature-map cell (a fused feature keeps cos ~0.87 to its own)
    feature_scale: float = 1 / 8  # feature map cells per image pixel


@dataclass(frozen=True)
class TrackingSequence:
    """A generated sequence. ``positions`` (T, N, 15, 3) world mm of everyone (also outside the space);
    ``inside`` (T, N) who is in the space (the ground truth); per frame ``detections`` (what the tracker gets)
    and ``detection_people`` (the person index of each detection, -1 for a ghost); ``identities`` (N, d) unit
    Re-ID vectors; ``gt_ids`` are person index + 1."""

    config: SequenceConfig
    seed: int
    cameras: tuple[Camera, ...]
    positions: np.ndarray  # (T, N, J, 3) mm
    inside: np.ndarray  # (T, N) bool
    detections: tuple[Poses3D, ...]
    detection_people: tuple[np.ndarray, ...]  # (P_t,) int
    identities: np.ndarray  # (N, d)

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    def gt(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Ground truth of a frame: ids (G,) and joints (G, 15, 3) mm of the people inside the space."""
        people = np.flatnonzero(self.inside[frame])
        return people + 1, self.positions[frame, people]


def template_pose() -> np.ndarray:
    """A standing adult (15, 3), mm, facing +x (left is +y), root above the origin, feet on the floor."""
    half = {
        "shoulder": (0.0, 180.0, 1420.0),
        "elbow": (-10.0, 215.0, 1130.0),
        "wrist": (20.0, 225.0, 880.0),
        "hip": (0.0, 105.0, 950.0),
        "knee": (20.0, 110.0, 510.0),
        "ankle": (-10.0, 110.0, 80.0),
    }
    pose = np.zeros((NUM_JOINTS, 3))
    pose[J["neck"]] = (0.0, 0.0, 1450.0)
    pose[J["nose"]] = (90.0, 0.0, 1610.0)
    pose[J["mid_hip"]] = (0.0, 0.0, 950.0)
    for name, (x, y, z) in half.items():
        pose[J[f"l_{name}"]] = (x, y, z)
        pose[J[f"r_{name}"]] = (x, -y, z)
    return pose


def ring_cameras(config: SequenceConfig) -> tuple[Camera, ...]:
    """``num_cameras`` cameras evenly around the space, looking at its centre at 1 m height."""
    angles = np.linspace(0, 2 * np.pi, config.num_cameras, endpoint=False) + np.pi / config.num_cameras
    return tuple(
        look_at(
            f"cam{i}",
            np.array([np.cos(a), np.sin(a), 0.0]) * config.camera_radius_mm + [0, 0, config.camera_height_mm],
            np.array([0.0, 0.0, 1000.0]),
            focal=config.focal_px,
            image_size=config.image_size,
        )
        for i, a in enumerate(angles)
    )


def _body_shapes(rng: np.random.Generator, n: int) -> np.ndarray:
    """One pose per person (n, 15, 3), facing +x, root at x = y = 0."""
    if _sample_poses is None:
        heights = rng.uniform(0.9, 1.1, n)
        return template_pose()[None] * heights[:, None, None]
    poses = _sample_poses(rng, n, activities=("standing", "walking"))
    left = poses[:, J["l_hip"], :2] - poses[:, J["r_hip"], :2]  # (n, 2), the body's +y
    heading = np.arctan2(left[:, 1], left[:, 0]) - np.pi / 2
    return _rotate_z(poses, -heading)


def _rotate_z(points: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate (n, K, 3) about the z axis by ``angle`` (n,) radians."""
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    out = points.copy()
    out[..., 0] = c * points[..., 0] - s * points[..., 1]
    out[..., 1] = s * points[..., 0] + c * points[..., 1]
    return out


# Walkers steer away from anyone nearer than _PERSONAL_MM and never come closer than _MIN_GAP_MM (root to root,
# about shoulder width: people pass and stand side by side, they do not walk through each other).
_PERSONAL_MM = 1000.0
_MIN_GAP_MM = 420.0


def _walk(config: SequenceConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Floor positions (T, N, 2) mm and headings (T, N) radians of everyone."""
    T, N, dt = config.num_frames, config.num_people, 1.0 / config.fps
    half = config.space_mm / 2
    inner = half - 600.0  # waypoints keep clear of the border

    def waypoint() -> np.ndarray:
        return rng.uniform(-inner, inner, 2)

    pos = np.zeros((N, 2))
    for i in range(N):  # start apart: nobody stands inside anybody
        pos[i] = waypoint()
        while i and np.linalg.norm(pos[:i] - pos[i], axis=1).min() < 800.0:
            pos[i] = waypoint()
    heading = rng.uniform(-np.pi, np.pi, N)
    target = np.stack([waypoint() for _ in range(N)])
    speed_pref = rng.uniform(*config.speed_mm_s, N)
    speed = speed_pref.copy()
    wait = np.zeros(N, dtype=np.int64)  # frames left standing
    partner = np.full(N, -1)  # who a person walks to meet
    away = np.zeros(N, dtype=np.int64)  # 1: walking out of the space, 2: walking back in
    since = np.zeros(N, dtype=np.int64)  # frames spent on the current target

    out_pos = np.zeros((T, N, 2))
    out_heading = np.zeros((T, N))
    for t in range(T):
        for i in range(N):
            if wait[i] > 0:
                wait[i] -= 1
                continue
            step = target[i] - pos[i]
            since[i] += 1
            if np.linalg.norm(step) < 150.0 or since[i] > 15 * config.fps:  # there, or stuck behind others
                if np.linalg.norm(step) >= 150.0 and partner[i] >= 0:
                    partner[partner[i]] = partner[i] = -1  # a meeting that cannot happen is called off
                    target[i] = waypoint()
                else:
                    _next_behaviour(i, config, rng, pos, target, wait, partner, away, waypoint)
                since[i] = 0
                continue
            # Steer to the target and away from anyone within a metre; slow down behind people.
            offsets = pos[i] - np.delete(pos, i, axis=0)  # (N - 1, 2)
            gaps = np.linalg.norm(offsets, axis=1)
            close = gaps < _PERSONAL_MM
            push = (offsets[close] / gaps[close, None] * (1 - gaps[close, None] / _PERSONAL_MM)).sum(axis=0)
            direction = step / np.linalg.norm(step) + 1.5 * push
            desired = np.arctan2(direction[1], direction[0])
            turn = (desired - heading[i] + np.pi) % (2 * np.pi) - np.pi
            max_turn = np.deg2rad(360.0) * dt  # a full turn per second at most: turning round takes ~0.5 s
            heading[i] += np.clip(turn, -max_turn, max_turn) + rng.normal(0, np.deg2rad(4.0))
            speed[i] += 0.1 * (speed_pref[i] - speed[i]) + rng.normal(0, 40.0)
            forward = np.array([np.cos(heading[i]), np.sin(heading[i])])
            ahead = (-offsets @ forward > 0.5 * gaps) & (gaps < 2 * _MIN_GAP_MM)
            brake = np.clip((gaps[ahead].min() - _MIN_GAP_MM) / _MIN_GAP_MM, 0.0, 1.0) if ahead.any() else 1.0
            moved = pos[i] + forward * max(speed[i], 200.0) * brake * dt
            if np.linalg.norm(np.delete(pos, i, axis=0) - moved, axis=1).min(initial=np.inf) >= _MIN_GAP_MM:
                pos[i] = moved
        out_pos[t] = pos
        out_heading[t] = heading
    return out_pos, out_heading


def _next_behaviour(i, config, rng, pos, target, wait, partner, away, waypoint) -> None:
    """What person ``i`` does on reaching its target (mutates the walkers' state)."""
    fps = config.fps
    half = config.space_mm / 2
    if partner[i] >= 0:  # arrived at a meeting spot: stand until the partner is there too, then a while more
        j = partner[i]
        if partner[j] == i and np.linalg.norm(target[j] - pos[j]) < 150.0:
            stand = int(rng.uniform(*config.meet_seconds) * fps)  # (the partner's own clock restarts too)
            wait[i] = wait[j] = stand
            partner[i] = partner[j] = -1
            target[i], target[j] = waypoint(), waypoint()
        else:
            wait[i] = 1
        return
    if away[i] == 1:  # outside: turn round and walk back in
        target[i] = waypoint()
        away[i] = 2
        return
    away[i] = 0
    r = rng.uniform()
    if r < config.exit_probability:
        # Step beyond the nearest border, then come back in: absent for well under a second.
        axis = int(np.argmax(np.abs(pos[i])))
        sign = np.sign(pos[i, axis]) or 1.0
        out = pos[i].copy()
        out[axis] = sign * (half + rng.uniform(*config.exit_depth_mm))
        target[i] = out
        away[i] = 1
        return
    if r < config.exit_probability + config.meet_probability:
        free = [j for j in range(len(pos)) if j != i and partner[j] < 0 and away[j] == 0 and wait[j] == 0]
        if free:
            j = min(free, key=lambda k: np.linalg.norm(pos[k] - pos[i]))
            mid = np.clip((pos[i] + pos[j]) / 2, -(half - 800.0), half - 800.0)
            side = rng.uniform(-np.pi, np.pi)
            offset = np.array([np.cos(side), np.sin(side)]) * rng.uniform(250.0, 320.0)  # shoulder to shoulder
            target[i], target[j] = mid + offset, mid - offset
            partner[i], partner[j] = j, i
            return
    target[i] = waypoint()


def make_sequence(config: SequenceConfig | None = None, *, seed: int = 0) -> TrackingSequence:
    """Generate a sequence (deterministic in ``seed``)."""
    config = config or SequenceConfig()
    if config.num_people < 1:
        raise ValueError(f"num_people must be >= 1, got {config.num_people}")
    rng = np.random.default_rng(seed)
    cameras = ring_cameras(config)
    shapes = _body_shapes(rng, config.num_people)  # (N, J, 3)
    floor, heading = _walk(config, rng)  # (T, N, 2), (T, N)
    T, N = heading.shape
    positions = _rotate_z(
        np.broadcast_to(shapes, (T, N, NUM_JOINTS, 3)).reshape(T * N, NUM_JOINTS, 3), heading.reshape(-1)
    ).reshape(T, N, NUM_JOINTS, 3)
    positions[..., :2] += floor[:, :, None]
    half = config.space_mm / 2
    inside = np.all(np.abs(positions[:, :, J["mid_hip"], :2]) <= half, axis=-1)

    common = rng.normal(size=config.feature_dim)
    common /= np.linalg.norm(common)
    own = rng.normal(size=(N, config.feature_dim))
    own /= np.linalg.norm(own, axis=1, keepdims=True)
    rho = config.appearance_similarity
    identities = np.sqrt(rho) * common + np.sqrt(1 - rho) * own
    identities /= np.linalg.norm(identities, axis=1, keepdims=True)

    detections, people = [], []
    ghosts: list[tuple[int, np.ndarray]] = []  # (frames left, pose)
    missed = np.zeros(N, dtype=bool)  # who the estimator missed in the previous frame
    for t in range(T):
        present = np.flatnonzero(inside[t])
        hidden = _mostly_hidden(positions[t, present], cameras)
        # An estimator loses a hidden person for a while, not for single frames: misses persist while hidden.
        p_miss = config.miss_rate + hidden * np.where(
            missed[present], config.hidden_miss_persist, config.hidden_miss_rate
        )
        dropped = rng.uniform(size=len(present)) < p_miss
        missed[:] = False
        missed[present[dropped]] = True
        kept = present[~dropped]
        joints = positions[t, kept] + rng.normal(0, config.joint_noise_mm, (len(kept), NUM_JOINTS, 3))
        if rng.uniform() < config.ghost_rate:
            # Ghosts of a volumetric estimator appear where two people's rays cross: between neighbours.
            roots = positions[t, present, J["mid_hip"], :2]
            near = [
                (a, b) for a in range(len(present)) for b in range(a) if np.linalg.norm(roots[a] - roots[b]) < 2000.0
            ]
            if near:
                a, b = near[rng.integers(len(near))]
                ghosts.append((int(rng.integers(1, 5)), (positions[t, present[a]] + positions[t, present[b]]) / 2))
        ghost_poses = [g + rng.normal(0, 3 * config.joint_noise_mm, g.shape) for _, g in ghosts]
        ghosts = [(n - 1, g) for n, g in ghosts if n > 1]
        all_joints = np.concatenate([joints, *[g[None] for g in ghost_poses]], axis=0)
        scores = np.concatenate([rng.uniform(0.6, 1.0, len(kept)), rng.uniform(0.2, 0.6, len(ghost_poses))])
        detections.append(Poses3D(joints=all_joints.reshape(-1, NUM_JOINTS, 3), scores=scores))
        people.append(np.concatenate([kept, -np.ones(len(ghost_poses), dtype=np.int64)]).astype(np.int64))
    return TrackingSequence(
        config=config,
        seed=seed,
        cameras=cameras,
        positions=positions,
        inside=inside,
        detections=tuple(detections),
        detection_people=tuple(people),
        identities=identities.astype(np.float32),
    )


def place_bodies(bodies: np.ndarray, positions: np.ndarray, offset: np.ndarray | None = None) -> np.ndarray:
    """Root-centred bodies mm, feet near z = 0, one per person, (N, J, 3) held all along
    (``synthetic.sample_poses``) or (T, N, J, 3) moving (``synthetic.sample_motions``), moved along a sequence's
    walks: each at its person's root and heading in ``positions`` (T, N, J, 3, the template poses of
    ``make_sequence``), the floor shifted by ``offset`` (x, y) mm. Returns (T, N, J, 3) world mm."""
    b = np.broadcast_to(bodies, positions.shape)  # (T, N, J, 3)
    heading = positions[:, :, J["r_shoulder"], :2] - positions[:, :, J["l_shoulder"], :2]  # (T, N, 2)
    own = b[:, :, J["r_shoulder"], :2] - b[:, :, J["l_shoulder"], :2]  # (T, N, 2)
    turn = np.arctan2(heading[..., 1], heading[..., 0]) - np.arctan2(own[..., 1], own[..., 0])  # (T, N)
    c, s = np.cos(turn)[..., None], np.sin(turn)[..., None]
    root = positions[:, :, J["mid_hip"], :2] + (np.zeros(2) if offset is None else np.asarray(offset)[:2])
    x = c * b[..., 0] - s * b[..., 1] + root[..., None, 0]
    y = s * b[..., 0] + c * b[..., 1] + root[..., None, 1]
    return np.stack([x, y, np.broadcast_to(b[..., 2], x.shape)], axis=-1)


def _mostly_hidden(joints: np.ndarray, cameras: tuple[Camera, ...]) -> np.ndarray:
    """(P,) bool: fewer than two views see at least half of the person's box (the estimator will struggle)."""
    if len(joints) == 0:
        return np.zeros(0, dtype=bool)
    occ = occlusion(Poses3D(joints=joints, scores=np.ones(len(joints))), cameras)
    return (occ.visible_fraction >= 0.5).sum(axis=1) < 2


# Capsule radii (mm) around each bone, by its distal joint, and of the head around the nose.
_DISTAL_RADIUS_MM = {
    "nose": 90.0,
    "mid_hip": 170.0,
    "shoulder": 70.0,
    "elbow": 55.0,
    "wrist": 45.0,
    "hip": 100.0,
    "knee": 80.0,
    "ankle": 60.0,
}
_BONE_RADIUS_MM = np.array([_DISTAL_RADIUS_MM[JOINTS[b].removeprefix("l_").removeprefix("r_")] for _, b in BONES])
_HEAD_RADIUS_MM = 110.0


def render_feature_maps(sequence: TrackingSequence, frame: int) -> torch.Tensor:
    """Re-ID feature maps (V, d, h, w) of one frame: everyone's silhouette painted far to near with their
    Re-ID vector plus fresh noise, on a background of noise that stays put (the room does not move).
    Deterministic in (seed, frame)."""
    cfg = sequence.config
    rng = np.random.default_rng((sequence.seed, frame, 7))
    joints = sequence.positions[frame]  # (N, J, 3)
    N = joints.shape[0]
    W, H = cfg.image_size
    w, h = max(1, round(W * cfg.feature_scale)), max(1, round(H * cfg.feature_scale))
    s = cfg.feature_scale
    pixels, depth, in_fov = project_views(sequence.cameras, joints.reshape(-1, 3))
    V = len(sequence.cameras)
    pixels = (pixels.reshape(V, N, NUM_JOINTS, 2) + 0.5) * s - 0.5  # feature-map cells
    depth = depth.reshape(V, N, NUM_JOINTS)
    in_front = np.asarray((in_fov.reshape(V, N, NUM_JOINTS) & (depth > 100.0)).all(axis=-1))  # (V, N)
    maps_t = _background(sequence, (V, cfg.feature_dim, h, w)).clone()
    maps = maps_t.numpy()  # (V, d, h, w), shares memory with maps_t
    for v in range(V):
        focal = sequence.cameras[v].K[0, 0] * s
        for p in np.argsort(-depth[v].mean(axis=1)):  # far to near: nearer people paint over
            if not in_front[v, p]:
                continue
            rows, cols = _silhouette(pixels[v, p], depth[v, p], focal, (w, h))
            noise = rng.normal(0, cfg.feature_noise, (len(rows), cfg.feature_dim))
            maps[v][:, rows, cols] = (sequence.identities[p] + noise).T
    return maps_t


_BACKGROUNDS: dict[tuple, torch.Tensor] = {}


def _background(sequence: TrackingSequence, shape: tuple[int, int, int, int]) -> torch.Tensor:
    """The sequence's static background noise (V, d, h, w), drawn once (drawing it per frame would take most
    of a frame's rendering time)."""
    key = (sequence.seed, sequence.config, shape)
    if key not in _BACKGROUNDS:
        if len(_BACKGROUNDS) >= 2:
            _BACKGROUNDS.clear()
        generator = torch.Generator().manual_seed(sequence.seed * 7919 + 17)
        _BACKGROUNDS[key] = torch.randn(shape, generator=generator).mul_(sequence.config.feature_noise)
    return _BACKGROUNDS[key]


_BONE_A, _BONE_B = BONE_ENDS


def _silhouette(cells: np.ndarray, depth: np.ndarray, focal: float, size: tuple[int, int]):
    """Feature-map cells (rows, cols) inside capsules around the projected bones (and a disc around the head)
    of one person: ``cells`` (J, 2) the joints in map cells, ``depth`` (J,) mm, ``focal`` in map cells."""
    w, h = size
    a, b = cells[_BONE_A], cells[_BONE_B]  # (B, 2)
    r = _BONE_RADIUS_MM * focal / np.maximum((depth[_BONE_A] + depth[_BONE_B]) / 2, 1.0)  # (B,) cells
    head = cells[J["nose"]]
    r_head = _HEAD_RADIUS_MM * focal / max(float(depth[J["nose"]]), 1.0)
    lo = np.minimum(np.minimum(a, b).min(axis=0) - r.max(), head - r_head)
    hi = np.maximum(np.maximum(a, b).max(axis=0) + r.max(), head + r_head)
    lo = np.maximum(np.floor(lo), 0).astype(int)
    hi = np.minimum(np.ceil(hi), [w - 1, h - 1]).astype(int)
    if np.any(hi < lo):
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    us, vs = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    q = np.stack([us.ravel(), vs.ravel()], axis=-1).astype(np.float64)  # (C, 2) cell centres
    ab = b - a
    t = np.clip(((q[:, None] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-9), 0.0, 1.0)  # (C, B)
    gap = np.linalg.norm(q[:, None] - (a + t[..., None] * ab), axis=-1)  # (C, B)
    inside = (gap <= r).any(axis=1) | (np.linalg.norm(q - head, axis=-1) <= r_head)
    hit = q[inside].astype(int)
    return hit[:, 1], hit[:, 0]
