"""Plausible 3D poses from joint angles: a small forward-kinematics body model with activity-shaped priors.

Person frame (before the random heading): x forward, y to the person's left, z up, mm; the root (mid_hip) sits
at x = y = 0 and the lower ankle 40-80 mm above the floor z = 0 (the ankle joint's height above the sole).
Every limb segment hangs along -z in its own frame and is swung by named joint angles, in degrees:

- shoulder/hip ``flex``: swings the segment forward (+x); ``abd``: sideways, away from the body;
- ``elbow`` and ``knee``: flexion of the distal segment (elbow forward, knee backward);
- torso ``pitch``: bends forward, ``roll``: leans sideways, ``twist``: turns the shoulders about the spine;
- head ``elev``: elevation of the neck -> nose direction above the torso's forward axis; ``yaw``: turns it.

Angles are sampled per activity, clipped to joint limits, then turned into positions all at once (numpy).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ...skeleton import NUM_JOINTS, J

ACTIVITIES: tuple[str, ...] = (
    "standing",
    "walking",
    "reaching",
    "bending",
    "crouching",
    "sitting",
    "arms_raised",
    "mixed",
)
# How often each activity is drawn when the caller does not choose.
_DEFAULT_WEIGHTS = {
    "standing": 0.16,
    "walking": 0.2,
    "reaching": 0.1,
    "bending": 0.08,
    "crouching": 0.07,
    "sitting": 0.09,
    "arms_raised": 0.07,
    "mixed": 0.23,
}
_LOWER = ("standing", "walking", "crouching", "sitting", "bending")  # what a mixture takes its legs from
_UPPER = ("standing", "walking", "reaching", "arms_raised", "crouching", "sitting")  # ... and its arms from

# Adult segment lengths, mm (roughly the 50th percentile; "spine" is mid_hip -> neck, "head" neck -> nose).
BONE_MM: dict[str, float] = {
    "thigh": 430.0,
    "shin": 420.0,
    "upper_arm": 300.0,
    "forearm": 270.0,
    "hip_half": 110.0,
    "shoulder_half": 180.0,
    "spine": 500.0,
    "head": 200.0,
}
SCALE_RANGE = (0.85, 1.15)  # adults
CHILD_SCALE_RANGE = (0.6, 0.85)
CHILD_PROBABILITY = 0.03
BONE_JITTER = 0.08  # per-bone relative jitter is clipped to +-8 %

# Joint limits, degrees. Per-side angles are named without the side prefix.
LIMITS: dict[str, tuple[float, float]] = {
    "torso_pitch": (-30.0, 100.0),
    "torso_roll": (-30.0, 30.0),
    "torso_twist": (-45.0, 45.0),
    "head_elev": (15.0, 100.0),
    "head_yaw": (-70.0, 70.0),
    "sh_flex": (-50.0, 180.0),
    "sh_abd": (-20.0, 180.0),
    "arm_inrot": (-40.0, 80.0),  # internal rotation of the upper arm: turns the forearm towards the belly
    "elbow": (0.0, 150.0),
    "hip_flex": (-30.0, 130.0),
    "hip_abd": (-15.0, 50.0),
    "knee": (0.0, 150.0),
}
_ARM = ("sh_flex", "sh_abd", "arm_inrot", "elbow")
_LEG = ("hip_flex", "hip_abd", "knee")
_SIDES = ("l", "r")


def _standing(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = {
        "torso_pitch": rng.normal(3, 4, n),
        "torso_roll": rng.normal(0, 3, n),
        "torso_twist": rng.normal(0, 8, n),
        "head_elev": rng.normal(62, 8, n),
        "head_yaw": rng.normal(0, 25, n),
    }
    for s in _SIDES:
        a[f"{s}_sh_flex"] = rng.normal(5, 12, n)
        a[f"{s}_sh_abd"] = rng.uniform(3, 25, n)
        a[f"{s}_arm_inrot"] = rng.uniform(-10, 50, n)
        a[f"{s}_elbow"] = rng.uniform(3, 60, n)
        a[f"{s}_hip_flex"] = rng.normal(0, 5, n)
        a[f"{s}_hip_abd"] = rng.uniform(0, 10, n)
        a[f"{s}_knee"] = rng.uniform(0, 12, n)
    return a


def _walking(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    phase = rng.uniform(0, 2 * np.pi, n)
    stride = rng.uniform(12, 32, n)  # hip swing amplitude, degrees
    a["torso_pitch"] = rng.uniform(0, 10, n)
    for s, shift in (("l", 0.0), ("r", np.pi)):
        p = phase + shift
        a[f"{s}_hip_flex"] = stride * np.sin(p) + rng.normal(0, 3, n)
        # The knee bends most in early swing, while the hip is moving forward (cos > 0).
        a[f"{s}_knee"] = 5 + 55 * np.clip(np.cos(p + 0.3), 0, 1) ** 1.5 + rng.uniform(0, 5, n)
        a[f"{s}_hip_abd"] = rng.uniform(0, 6, n)
        a[f"{s}_sh_flex"] = -0.8 * stride * np.sin(p) + rng.normal(0, 5, n)  # arms swing against the legs
        a[f"{s}_sh_abd"] = rng.uniform(3, 15, n)
        a[f"{s}_elbow"] = rng.uniform(10, 50, n)
    return a


def _arm_mask(rng: np.random.Generator, n: int, *, both: float) -> dict[str, np.ndarray]:
    """Which arms take part: both with probability ``both``, else one at random."""
    both_arms = rng.random(n) < both
    left = rng.random(n) < 0.5
    return {"l": both_arms | left, "r": both_arms | ~left}


def _reaching(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    a["torso_pitch"] = rng.uniform(0, 25, n)
    a["torso_twist"] = rng.normal(0, 15, n)
    for s, m in _arm_mask(rng, n, both=0.3).items():
        a[f"{s}_sh_flex"] = np.where(m, rng.uniform(50, 150, n), a[f"{s}_sh_flex"])
        a[f"{s}_sh_abd"] = np.where(m, rng.uniform(-10, 40, n), a[f"{s}_sh_abd"])
        a[f"{s}_elbow"] = np.where(m, rng.uniform(0, 50, n), a[f"{s}_elbow"])
    return a


def _bending(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    pitch = rng.uniform(30, 95, n)
    a["torso_pitch"] = pitch
    a["head_elev"] = rng.uniform(45, 95, n)  # people look up out of a bend
    for s in _SIDES:
        a[f"{s}_sh_flex"] = pitch + rng.normal(0, 20, n)  # arms hang towards the floor
        a[f"{s}_elbow"] = rng.uniform(0, 60, n)
        a[f"{s}_knee"] = rng.uniform(0, 35, n)
        a[f"{s}_hip_flex"] = a[f"{s}_knee"] * rng.uniform(0.3, 0.6, n)
    return a


def _crouching(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    a["torso_pitch"] = rng.uniform(15, 55, n)
    a["head_elev"] = rng.uniform(45, 90, n)
    hip = rng.uniform(70, 115, n)
    for s in _SIDES:
        a[f"{s}_hip_flex"] = hip + rng.normal(0, 5, n)
        a[f"{s}_knee"] = hip + rng.uniform(5, 40, n)  # shins lean forward
        a[f"{s}_hip_abd"] = rng.uniform(5, 30, n)
        a[f"{s}_sh_flex"] = rng.uniform(0, 80, n)
        a[f"{s}_elbow"] = rng.uniform(20, 100, n)
    return a


def _sitting(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    a["torso_pitch"] = rng.uniform(-15, 20, n)
    hip = rng.uniform(70, 100, n)
    for s in _SIDES:
        a[f"{s}_hip_flex"] = hip + rng.normal(0, 4, n)
        a[f"{s}_knee"] = hip + rng.uniform(-25, 15, n)  # shins about vertical, feet a bit forward or back
        a[f"{s}_hip_abd"] = rng.uniform(0, 20, n)
        a[f"{s}_sh_flex"] = rng.uniform(-10, 50, n)
        a[f"{s}_elbow"] = rng.uniform(30, 100, n)
    return a


def _arms_raised(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    a = _standing(rng, n)
    for s, m in _arm_mask(rng, n, both=0.5).items():
        sideways = rng.random(n) < 0.5
        flex = np.where(sideways, rng.uniform(-10, 40, n), rng.uniform(130, 175, n))
        abd = np.where(sideways, rng.uniform(100, 175, n), rng.uniform(0, 30, n))
        a[f"{s}_sh_flex"] = np.where(m, flex, a[f"{s}_sh_flex"])
        a[f"{s}_sh_abd"] = np.where(m, abd, a[f"{s}_sh_abd"])
        a[f"{s}_elbow"] = np.where(m, rng.uniform(0, 70, n), a[f"{s}_elbow"])
    return a


_SAMPLERS = {
    "standing": _standing,
    "walking": _walking,
    "reaching": _reaching,
    "bending": _bending,
    "crouching": _crouching,
    "sitting": _sitting,
    "arms_raised": _arms_raised,
}


def _mixed(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Legs and torso from one activity, each arm from another (the same one for both arms half the time)."""
    lower = rng.integers(len(_LOWER), size=n)
    upper = rng.integers(len(_UPPER), size=(2, n))
    upper[1] = np.where(rng.random(n) < 0.5, upper[0], upper[1])
    out = _draw(rng, np.array(_LOWER)[lower])
    for side, choice in zip(_SIDES, upper, strict=True):
        arms = _draw(rng, np.array(_UPPER)[choice])
        for k in _ARM:
            out[f"{side}_{k}"] = arms[f"{side}_{k}"]
    return out


def _draw(rng: np.random.Generator, labels: np.ndarray) -> dict[str, np.ndarray]:
    """Angles for poses labelled with activity names (n,), each activity sampled for its own poses."""
    n = labels.shape[0]
    out: dict[str, np.ndarray] = {}
    for name in dict.fromkeys(labels.tolist()):
        index = np.flatnonzero(labels == name)
        angles = _mixed(rng, index.size) if name == "mixed" else _SAMPLERS[name](rng, index.size)
        for k, v in angles.items():
            out.setdefault(k, np.zeros(n))[index] = v
    return out


def _rot(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) about the x (0), y (1) or z (2) axis by right-handed angles in degrees."""
    a = np.deg2rad(degrees)
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    R[:, axis, axis] = 1.0
    R[:, i, i] = c
    R[:, j, j] = c
    R[:, i, j] = -s
    R[:, j, i] = s
    return R


def _bone_lengths(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    """Per-person segment lengths, mm: a body scale times a small per-segment jitter, left and right alike."""
    adult = np.clip(rng.normal(1.0, 0.055, n), *SCALE_RANGE)
    child = rng.uniform(*CHILD_SCALE_RANGE, n)
    scale = np.where(rng.random(n) < CHILD_PROBABILITY, child, adult)
    return {
        k: v * scale * np.clip(rng.normal(1.0, 0.03, n), 1 - BONE_JITTER, 1 + BONE_JITTER) for k, v in BONE_MM.items()
    }


def _resolve_labels(rng: np.random.Generator, n: int, activities) -> np.ndarray:
    if activities is None:
        weights: Mapping[str, float] = _DEFAULT_WEIGHTS
    elif isinstance(activities, str):
        weights = {activities: 1.0}
    elif isinstance(activities, Mapping):
        weights = activities
    else:
        weights = dict.fromkeys(activities, 1.0)
    unknown = [a for a in weights if a not in ACTIVITIES]
    if unknown or not weights:
        raise ValueError(f"unknown activities {unknown}; valid activities: {', '.join(ACTIVITIES)}")
    names = list(weights)
    p = np.asarray([weights[a] for a in names], dtype=np.float64)
    return np.array(names)[rng.choice(len(names), size=n, p=p / p.sum())]


def sample_poses(
    rng: np.random.Generator,
    n: int,
    *,
    activities: str | Sequence[str] | Mapping[str, float] | None = None,
) -> np.ndarray:
    """``n`` random poses (n, 15, 3), mm, z up, feet on the floor z = 0, root at x = y = 0, random heading.

    ``activities``: one name, several (drawn uniformly) or a mapping name -> weight; default: a mix of all
    (see ``ACTIVITIES``).
    """
    labels = _resolve_labels(rng, n, activities)
    if n == 0:
        return np.zeros((0, NUM_JOINTS, 3))
    angles = _draw(rng, labels)
    _clip_to_limits(angles)
    L = _bone_lengths(rng, n)
    return _forward_kinematics(angles, L, heading=rng.uniform(0, 360, n), foot_mm=rng.uniform(40, 80, n))


def _clip_to_limits(angles: dict[str, np.ndarray]) -> None:
    """Each angle clipped to its joint's ``LIMITS``, in place (left and right share one limit)."""
    for k, v in angles.items():
        lo, hi = LIMITS[k.split("_", 1)[1] if k[:2] in ("l_", "r_") else k]
        np.clip(v, lo, hi, out=v)


def sample_motions(
    rng: np.random.Generator,
    n: int,
    num_frames: int,
    *,
    activities: str | Sequence[str] | Mapping[str, float] | None = None,
    key_frames: tuple[int, int] = (25, 75),
) -> np.ndarray:
    """``n`` people moving over ``num_frames`` frames (T, n, 15, 3), mm, in the frame of ``sample_poses``: each
    person goes from one sampled posture to the next (a new one every ``key_frames`` frames, drawn per person),
    their joint angles eased between the two, with one body (bone lengths) and heading all along. A still body
    would hold every limb where the last frame had it, which no real person does for long."""
    if n == 0:
        return np.zeros((num_frames, 0, NUM_JOINTS, 3))
    lo, hi = key_frames
    K = num_frames // lo + 2  # postures per person: enough to span the frames at the shortest spacing
    keys = _draw(rng, _resolve_labels(rng, K * n, activities))  # (K * n,) per angle, key-major
    _clip_to_limits(keys)
    # Key times per person, a random phase first so that people do not all change posture together.
    gaps = rng.integers(lo, hi + 1, size=(K, n))
    times = np.cumsum(gaps, axis=0) - rng.integers(0, lo, size=n)[None]  # (K, n), increasing
    t = np.arange(num_frames)[:, None]  # (T, 1)
    seg = np.clip((times[None] <= t[..., None]).sum(1) - 1, 0, K - 2)  # (T, n): the key before each frame
    people = np.arange(n)[None]
    start, end = times[seg, people], times[seg + 1, people]
    u = np.clip((t - start) / np.maximum(end - start, 1), 0.0, 1.0)
    ease = u * u * (3.0 - 2.0 * u)  # smoothstep: no jerk at the keys
    angles = {}
    for k, v in keys.items():
        v = v.reshape(K, n)
        angles[k] = ((1.0 - ease) * v[seg, people] + ease * v[seg + 1, people]).reshape(-1)
    L = {k: np.tile(v, num_frames) for k, v in _bone_lengths(rng, n).items()}
    heading = np.tile(rng.uniform(0, 360, n), num_frames)
    foot = np.tile(rng.uniform(40, 80, n), num_frames)
    return _forward_kinematics(angles, L, heading=heading, foot_mm=foot).reshape(num_frames, n, NUM_JOINTS, 3)


def _forward_kinematics(
    a: dict[str, np.ndarray], L: dict[str, np.ndarray], *, heading: np.ndarray, foot_mm: np.ndarray
) -> np.ndarray:
    n = heading.shape[0]
    down = np.array([0.0, 0.0, -1.0])
    out = np.zeros((n, NUM_JOINTS, 3))
    R_pelvis = _rot(2, heading)  # (n, 3, 3)
    R_torso = R_pelvis @ _rot(2, a["torso_twist"]) @ _rot(1, a["torso_pitch"]) @ _rot(0, -a["torso_roll"])
    neck = R_torso[:, :, 2] * L["spine"][:, None]  # mid_hip is the origin
    out[:, J["neck"]] = neck
    elev = np.deg2rad(a["head_elev"])
    yaw = np.deg2rad(a["head_yaw"])
    head_dir = np.stack([np.cos(elev) * np.cos(yaw), np.cos(elev) * np.sin(yaw), np.sin(elev)], axis=-1)
    out[:, J["nose"]] = neck + np.einsum("nij,nj->ni", R_torso, head_dir) * L["head"][:, None]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        # Arm: shoulders a little below the neck, on the torso's lateral axis.
        shoulder = (
            neck
            + R_torso[:, :, 1] * (sign * L["shoulder_half"])[:, None]
            - R_torso[:, :, 2] * (0.06 * L["spine"])[:, None]
        )
        R_upper = (
            R_torso
            @ _rot(0, sign * a[f"{side}_sh_abd"])
            @ _rot(1, -a[f"{side}_sh_flex"])
            @ _rot(2, -sign * a[f"{side}_arm_inrot"])
        )
        elbow = shoulder + (R_upper @ down) * L["upper_arm"][:, None]
        R_fore = R_upper @ _rot(1, -a[f"{side}_elbow"])
        wrist = elbow + (R_fore @ down) * L["forearm"][:, None]
        # Leg: flexion is applied outside abduction so that spread knees stay spread when the thigh is raised.
        hip = R_pelvis[:, :, 1] * (sign * L["hip_half"])[:, None]
        R_thigh = R_pelvis @ _rot(1, -a[f"{side}_hip_flex"]) @ _rot(0, sign * a[f"{side}_hip_abd"])
        knee = hip + (R_thigh @ down) * L["thigh"][:, None]
        R_shin = R_thigh @ _rot(1, a[f"{side}_knee"])
        ankle = knee + (R_shin @ down) * L["shin"][:, None]
        for name, p in (("shoulder", shoulder), ("elbow", elbow), ("wrist", wrist)):
            out[:, J[f"{side}_{name}"]] = p
        for name, p in (("hip", hip), ("knee", knee), ("ankle", ankle)):
            out[:, J[f"{side}_{name}"]] = p
    ankles_z = out[:, [J["l_ankle"], J["r_ankle"]], 2].min(axis=1)
    out[:, :, 2] += (foot_mm - ankles_z)[:, None]
    # A hand or knee may not go through the floor: lift the whole body where one would (rare, deep bends).
    lowest = out[:, :, 2].min(axis=1)
    out[:, :, 2] += np.maximum(0.0, 20.0 - lowest)[:, None]
    return out
