"""Development sets that look like the real failures, and the table that scores them (``voxeltrack bench 3d``).

Each set is a real rig (or the court) with the capture space the pipeline fits to it (``rig.fit_space``),
people from ``sample_poses`` weighted towards interaction (reaching, crouching, sitting), detector failures
as grouping detectors make them on real footage (``Corruption.realistic``, image pixels), and heatmaps
rendered from those detections as ``voxeltrack run`` renders a detections session (``frame_heatmaps``):

- close groups (Shelf, Campus, Panoptic, pizza rigs): two to four people 0.4-1.2 m apart, most facing a
  neighbour (``Placement.close_groups``);
- Panoptic-like: the Panoptic demo's five HD cameras, three people anywhere in the middle of the room, with
  the default corruption and with the realistic one;
- court: 28 x 15 m, 8 cameras (a held-out random rig), 10 people in close groups.

The Panoptic-like set with the default corruption is also scored as a COCO-17 detector reports it
(``in_layout``): its neck and mid-hip are then the means of the shoulders and of the hips, converted on load
as a COCO results file is (``skeleton.convert_keypoints``), while the true joints stay the body's.

Every set is scored twice, with the detections grouped into people (what OpenPose or a top-down detector
gives) and ungrouped (the paper's bottom-up input, ``io.detections.ungrouped``): ours sees the same heatmaps
either way and gets the views as ``PoseEstimator.estimate(views=...)``; the triangulation reference
(``baselines.triangulate_people``) needs the grouping and runs on grouped input only. True poses are all the
placed people (each has its root in view of two or more cameras, occluded or not).

Ours is the estimator at its own defaults: root peaks from score 0.3, the poses the refinement found no support
for dropped. Those are the poses a track can start from. ``voxeltrack run`` (``pipeline.load_estimator``) also
reports weaker roots and the unsupported poses, which the tracker lets continue a track and drops otherwise;
scored per frame with the rest, they would count as ghosts that no track output holds.
"""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..baselines import triangulate_people
from ..camera import Camera, look_at
from ..coverage import fit_space
from ..estimate import PoseEstimator, apply_root_rule
from ..failures import FailureScores, failure_scores, pcp_all
from ..heatmaps import frame_heatmaps
from ..io.detections import FrameDetections, ungrouped
from ..metrics import ap_mpjpe
from ..paths import REPO_ROOT
from ..skeleton import JOINTS, LAYOUT_JOINTS, convert_keypoints
from ..training.synthetic import Corruption, Placement, Scene, make_scene, sample_poses
from ..training.synthetic.cameras import RigArrays
from ..volume import Space

DEV_SEED = 2_000_003  # far from training's seeds and from bench/estimate3d.py's held-out stream
# Interaction: more reaching across, crouching and sitting than the training mix.
INTERACTION = {
    "standing": 0.2,
    "walking": 0.15,
    "reaching": 0.25,
    "crouching": 0.1,
    "sitting": 0.1,
    "bending": 0.05,
    "arms_raised": 0.05,
    "mixed": 0.1,
}
SHELF_FIXTURE = REPO_ROOT / "tests" / "fixtures" / "shelf_calibration.json"


@dataclass(frozen=True)
class DevSet:
    name: str
    cameras: tuple[Camera, ...]
    space: Space
    scenes: tuple[Scene, ...]


def dev_set(
    name: str,
    cameras: Sequence[Camera],
    *,
    num_frames: int = 20,
    people: tuple[int, int] = (2, 4),
    placement: Placement | None = None,
    corruption: Corruption | None = None,
    seed: int = DEV_SEED,
    space: Space | None = None,
) -> DevSet:
    """``num_frames`` scenes of ``people[0]``..``people[1]`` people (inclusive) on ``cameras`` in ``space``
    (default: the one ``fit_space`` chooses for them); close groups and realistic corruption unless told
    otherwise."""
    cameras = tuple(cameras)
    space = space or fit_space(cameras)[0]
    rng = np.random.default_rng(seed)
    counts = rng.integers(people[0], people[1] + 1, num_frames)
    poses = sample_poses(rng, int(counts.sum()), activities=INTERACTION)
    rig = RigArrays.of(cameras)
    starts = np.concatenate([[0], np.cumsum(counts)])
    scenes = tuple(
        make_scene(
            rng,
            cameras,
            space,
            num_people=int(n),
            corruption=corruption or Corruption.realistic(),
            poses=poses[starts[i] : starts[i + 1]],
            placement=placement or Placement.close_groups(),
            rig=rig,
            render="detections",
        )
        for i, n in enumerate(counts)
    )
    return DevSet(name, cameras, space, scenes)


def in_layout(data: DevSet, layout: str, name: str) -> DevSet:
    """``data`` as a detector of ``layout`` (``skeleton.LAYOUT_JOINTS``) would report its people: each 2D
    person's keypoints in that layout (its joints absent from the paper's 15, a COCO eye or ear, undetected),
    converted back on load as a detections file of that layout is (the neck and mid-hip of COCO-17 become the
    means of the shoulders and of the hips, scored by their minimum), and the heatmaps rendered from them
    again. Candidates and true poses stay as they were."""
    names = LAYOUT_JOINTS[layout]
    index = {n: i for i, n in enumerate(JOINTS)}
    scenes = []
    for scene in data.scenes:
        views = []
        for det in scene.detections:
            out = np.zeros((len(det.people), len(names), 3))
            for k, n in enumerate(names):
                if n in index:
                    out[:, k] = det.people[:, index[n]]
            views.append(FrameDetections(people=convert_keypoints(out, layout), candidates=det.candidates))
        size = (int(scene.heatmaps.shape[-1]), int(scene.heatmaps.shape[-2]))
        scenes.append(replace(scene, detections=tuple(views), heatmaps=frame_heatmaps(data.cameras, views, size)))
    return DevSet(name, data.cameras, data.space, tuple(scenes))


def shelf_cameras(shared_dir: Path | None) -> list[Camera] | None:
    """The Shelf rig: the shared calibrations where present, else the committed test fixture."""
    from ..io.calibration import load_calibration
    from ..training.synthetic.cameras import REAL_IMAGE_SIZES

    for path in ([shared_dir / "data" / "calibrations" / "calibration_shelf.json"] if shared_dir else []) + [
        SHELF_FIXTURE
    ]:
        if path.is_file():
            return [replace(c, image_size=REAL_IMAGE_SIZES["shelf"]) for c in load_calibration(path).cameras]
    return None


def dev_sets(shared_dir: Path | None, *, num_frames: int = 20) -> list[DevSet]:
    """The sets whose rigs are at hand: Shelf always (fixture), Campus, Panoptic and pizza from the shared
    folder (``../shared``) when present, and the court."""
    from ..training.synthetic import real_rigs

    sets = []
    shelf = shelf_cameras(shared_dir)
    if shelf is not None:
        sets.append(dev_set("shelf, close groups", shelf, num_frames=num_frames))
    rigs = real_rigs(shared_dir) if shared_dir is not None and shared_dir.is_dir() else {}
    if "campus" in rigs:
        sets.append(dev_set("campus, close groups", rigs["campus"], num_frames=num_frames))
    if "panoptic" in rigs:
        sets.append(dev_set("panoptic, close groups", rigs["panoptic"], num_frames=num_frames))
        # Panoptic-like: three people where the five HD cameras all look (2 m inside the fitted space's walls,
        # as in the Panoptic captures), with the default corruption (point 3's target) and the realistic one.
        central = Placement(wall_margin=2000.0)
        for label, corruption in (("default", Corruption.default()), ("realistic", Corruption.realistic())):
            sets.append(
                dev_set(
                    f"panoptic-like, 3 people, {label}",
                    rigs["panoptic"],
                    num_frames=num_frames,
                    people=(3, 3),
                    placement=central,
                    corruption=corruption,
                )
            )
        # The judged Panoptic captures come as COCO-17 people: the same scenes as that layout reports them.
        sets.append(in_layout(sets[-2], "coco17", "panoptic-like, 3 people, default, COCO-17"))
    if shared_dir is not None and (shared_dir / "data" / "pizza_demo").is_dir():
        from ..io.calibration import load_calibration
        from .real import pizza_demo_session

        with tempfile.TemporaryDirectory() as tmp:
            folder = pizza_demo_session(shared_dir / "data", Path(tmp) / "pizza")
            pizza = list(load_calibration(folder / "calibration.json").cameras)
        sets.append(dev_set("pizza, close groups", pizza, num_frames=num_frames))
    court = court_rig()
    # The court's cameras see far beyond its lines (the fitted space is 40 m a side): its space is the court's,
    # as a session.json would state it.
    space = Space.with_voxel_size(np.array([0.0, 0.0, 1125.0]), np.array([28000.0, 15000.0, 2500.0]), 62.5)
    sets.append(
        dev_set(
            "court 28x15 m, 8 views, 10 people", court, num_frames=max(5, num_frames // 2), people=(10, 10), space=space
        )
    )
    return sets


def court_rig(*, length: float = 28000.0, width: float = 15000.0) -> list[Camera]:
    """Eight 1920x1080 cameras 6 m up around a ``length`` x ``width`` mm court centred on the origin (four
    corners, four side midpoints), each looking across it with an 80 degree horizontal field of view."""
    hx, hy = length / 2 + 1500.0, width / 2 + 1500.0
    spots = [(sx * hx, sy * hy) for sx in (-1, 1) for sy in (-1, 1)] + [(0, hy), (0, -hy), (hx, 0), (-hx, 0)]
    W, H = 1920, 1080
    focal = W / 2 / np.tan(np.deg2rad(80.0) / 2)
    K = np.array([[focal, 0.0, (W - 1) / 2], [0.0, focal, (H - 1) / 2], [0.0, 0.0, 1.0]])
    cameras = []
    for k, (x, y) in enumerate(spots):
        cam = look_at(
            f"court{k}", np.array([x, y, 6000.0]), np.array([-0.2 * x, -0.2 * y, 1000.0]), focal=1.0, image_size=(W, H)
        )
        cameras.append(replace(cam, K=K))
    return cameras


@dataclass(frozen=True)
class DevResult:
    ap25: float  # percent
    ap50: float
    mpjpe: float  # mm
    pcp: float  # percent
    failures: FailureScores
    ms: float  # median per frame


def _score(preds: list[np.ndarray], scores: list[np.ndarray], data: DevSet, ms: list[float]) -> DevResult:
    gts = [s.poses for s in data.scenes]
    ap = ap_mpjpe(preds, scores, gts)
    return DevResult(
        ap25=100 * ap.ap[25],
        ap50=100 * ap.ap[50],
        mpjpe=ap.mpjpe,
        pcp=100 * pcp_all(preds, gts),
        failures=failure_scores(preds, gts),
        ms=float(np.median(ms)),
    )


def _views(scene: Scene, grouped: bool) -> tuple[FrameDetections, ...]:
    return scene.detections if grouped else tuple(ungrouped(v) for v in scene.detections)


def evaluate_ours(estimator: PoseEstimator, data: DevSet, *, grouped: bool) -> DevResult:
    """The 3D stage on the set's heatmaps, given the views grouped or not; ms: the ``estimate`` call."""
    hm = data.scenes[0].heatmaps
    rig = estimator.rig(data.cameras, data.space, (int(hm.shape[-1]), int(hm.shape[-2])))
    estimator.estimate(rig, apply_root_rule(hm.clone()), views=_views(data.scenes[0], grouped))  # warm-up
    preds, scores, ms = [], [], []
    for scene in data.scenes:
        heatmaps = apply_root_rule(scene.heatmaps.clone())
        views = _views(scene, grouped)
        t = time.perf_counter()
        est = estimator.estimate(rig, heatmaps, views=views)
        ms.append((time.perf_counter() - t) * 1000)
        preds.append(est.poses.joints)
        scores.append(est.poses.scores)
    return _score(preds, scores, data, ms)


def evaluate_triangulation(data: DevSet) -> DevResult:
    """The triangulation reference on the grouped detections."""
    preds, scores, ms = [], [], []
    for scene in data.scenes:
        t = time.perf_counter()
        poses = triangulate_people(data.cameras, scene.detections)
        ms.append((time.perf_counter() - t) * 1000)
        preds.append(poses.joints)
        scores.append(poses.scores)
    return _score(preds, scores, data, ms)


_HEAD = (
    f"{'set':<34} {'input':<9} {'method':<13} {'AP25':>5} {'AP50':>5} {'MPJPE':>7} {'med':>5} {'p90':>6} "
    f"{'>100':>5} {'conf':>5} {'dup':>5} {'ghost':>5} {'miss':>5} {'PCP3D':>5} {'ms':>6}"
)


def _row(name: str, grouping: str, method: str, r: DevResult) -> str:
    f = r.failures
    return (
        f"{name:<34} {grouping:<9} {method:<13} {r.ap25:5.1f} {r.ap50:5.1f} {r.mpjpe:7.1f} {f.median:5.1f} "
        f"{f.p90:6.1f} {100 * f.over_100:5.1f} {100 * f.confusion:5.1f} {100 * f.duplicates:5.1f} "
        f"{100 * f.ghosts:5.1f} {100 * f.misses:5.1f} {r.pcp:5.1f} {r.ms:6.1f}"
    )


def table(rows: Sequence[tuple[str, str, str, DevResult]]) -> str:
    lines = [_HEAD, "-" * len(_HEAD)]
    lines += [_row(*r) for r in rows]
    lines.append(
        "MPJPE, med(ian), p90: mm over matched joints (MPJPE by the Panoptic protocol); >100: % of matched joints "
        "over 100 mm; conf: % of matched joints nearer another person's same joint; dup / ghost / miss: % of true "
        "poses; PCP3D: every true pose an actor; ms: median per frame (ours: estimate(), without rendering)"
    )
    lines.append(
        "ours: the estimator at its own defaults (roots from score 0.3, poses without support dropped), the poses "
        "a track can start from; voxeltrack run also hands the tracker weaker poses, which only continue a track"
    )
    short = [n.replace("_", "")[:6] for n in JOINTS]
    head = f"{'per-joint mean, mm':<34} {'input':<9} {'method':<13} " + " ".join(f"{s:>6}" for s in short)
    lines += ["", head, "-" * len(head)]
    for name, grouping, method, r in rows:
        lines.append(
            f"{name:<34} {grouping:<9} {method:<13} " + " ".join(f"{v:6.0f}" for v in r.failures.per_joint_mean)
        )
    return "\n".join(lines)


def devsets_table(
    estimator: PoseEstimator,
    shared_dir: Path | None,
    *,
    num_frames: int = 20,
    threads: int = 2,
    progress: Callable[[str], None] | None = None,
) -> str:
    """The dev-set table: each set x {grouped, ungrouped} x {ours, triangulation (grouped only)}, then the
    mean error per joint type, then the room line (ours beside the keypoint-noise triangulation figure)."""
    torch.set_num_threads(threads)
    rows: list[tuple[str, str, str, DevResult]] = []
    for data in dev_sets(shared_dir, num_frames=num_frames):
        if progress is not None:
            progress(data.name)
        rows.append((data.name, "grouped", "ours", evaluate_ours(estimator, data, grouped=True)))
        rows.append((data.name, "grouped", "triangulation", evaluate_triangulation(data)))
        rows.append((data.name, "ungrouped", "ours", evaluate_ours(estimator, data, grouped=False)))
    return "\n".join([table(rows), "", room_line(estimator, num_frames=num_frames)])


def room_line(estimator: PoseEstimator, *, num_frames: int = 20) -> str:
    """Point 3's first target on estimate3d.py's room set (default corruption): our MPJPE beside plain triangulation
    of the true joints at the set's keypoint noise alone."""
    from .estimate3d import evaluate, held_out_set, keypoint_noise_error

    room = held_out_set(num_frames=num_frames)
    ours = evaluate(estimator, room).mpjpe
    mean, median = keypoint_noise_error(room, Corruption.default().pixel_noise)
    return (
        f"room 10x10x4 m, 5 views, 4 people ({num_frames} frames, default corruption): ours MPJPE {ours:.1f} mm; "
        f"the true joints triangulated at the keypoint noise alone {mean:.1f} mm (median {median:.1f}); "
        f"target: ours <= that figure"
    )
