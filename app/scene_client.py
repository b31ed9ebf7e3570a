"""One browser client's view of the 3D scene: its session, frame and selection, what its panel's widgets do
(``scene_panel`` builds them), and the drawing of a frame into its own scene. The selection goes to the page
(localStorage), whose Tracks panel edits it; edits from anywhere come back through ``session_changed``."""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from typing import TYPE_CHECKING

import numpy as np
import viser

from voxeltrack.edits import Edit, followed_selection
from voxeltrack.io.results import RunMeta
from voxeltrack.tracks import Tracks

from .errors import AppError
from .frame_view import FrameView
from .overlays import blend, overlay_rgba
from .scene_draw import (
    BONE_THICKNESS_M,
    PEAK_OPACITY,
    PEAK_RADIUS_M,
    VOXEL_POINT_SIZE,
    SceneFrame,
    frustum_shape,
    peak_colors,
    skeletons,
    voxel_cloud,
)
from .scene_nodes import LabelPool, SpherePool
from .scene_panel import NO_SESSION, SELECT_HINT, build_panel, set_value

if TYPE_CHECKING:
    from .scene import SceneServer

log = logging.getLogger("voxeltrack.scene")
PICTURE_WIDTH = 192  # px of the pictures shown in the camera frustums
MAX_PLAY_FPS = 15.0


class ClientScene:
    """Session, frame and selection of one client, and everything it draws. Thread-safe: GUI callbacks,
    the player thread and session refreshes may call in at once; drawing is serialised, latest frame wins."""

    def __init__(self, owner: SceneServer, client: viser.ClientHandle) -> None:
        self.owner = owner
        self.state = owner.state
        self.client = client
        self.session: str | None = None
        self.frame = 0
        self.selected: int | None = None
        self.highlighted: tuple[int, ...] = ()  # tracks the review panel points at
        self.tab = ""  # the token of the page's tab that embeds this client
        self.frames_drawn = 0
        self.last_draw_ms = 0.0  # the last frame's 3D content, ms
        self.last_views_ms = 0.0  # the last frame's views in the frustums, ms
        self._drawn_view: tuple[FrameView, RunMeta, int] | None = None
        self._frame_numbers = np.zeros(0, np.int64)
        self._meta: RunMeta | None = None
        self._scene_frame: SceneFrame | None = None
        self._frustums: list[viser.CameraFrustumHandle] = []
        scene = client.scene
        self._joints = SpherePool(scene, "/vt/people/joints", on_click=self._on_joint_click)
        self._peaks = SpherePool(scene, "/vt/peaks", opacity=PEAK_OPACITY)
        # Labels are drawn over everything (viser's labels skip the depth test): the ids large, the peaks'
        # scores small, so that an id is never lost behind a score.
        self._person_labels = LabelPool(scene, "/vt/people/label", anchor="bottom-center", font_scale=1.6)
        self._peak_labels = LabelPool(scene, "/vt/peak_label", anchor="top-center", font_scale=0.75)
        self._drawn_ids = np.zeros(0, np.int64)  # track id of each person drawn, for clicks
        self._drawn_J = 15
        self._draw_lock = threading.Lock()
        self._want: int | None = None
        self._busy = False
        self._playing = threading.Event()
        self._closed = False
        self._build_gui()

    # --- GUI -----------------------------------------------------------------------------------------

    def _build_gui(self) -> None:
        p = self.panel = build_panel(self.client.gui, self._session_options())
        p.session.on_update(lambda _: self._session_picked())
        p.frame.on_update(lambda _: self.request(int(p.frame.value)))
        p.prev.on_click(lambda _: self.step(-1))
        p.next.on_click(lambda _: self.step(+1))
        p.play.on_click(lambda _: self.toggle_play())
        for g in p.show_widgets():
            g.on_update(lambda _: self.request(self.frame))

    def _session_options(self) -> tuple[str, ...]:
        names = [n for n in self.state.workspace.names() if self.state.workspace.has_results(n)]
        return tuple(names) or (NO_SESSION,)

    def _session_picked(self) -> None:
        value = str(self.panel.session.value)
        if value != self.session and value != NO_SESSION:
            self.open(value)

    # --- session and frame ---------------------------------------------------------------------------

    def open(self, name: str | None) -> None:
        """Show session ``name`` (or the first with results), from its first frame."""
        options = self._session_options()
        self.panel.session.options = options
        if name not in options:
            name = options[0]
        if name == NO_SESSION:
            self._clear()
            self.session = None
            return
        results = self.state.workspace.results(name)
        self._playing.clear()
        with self._draw_lock:
            self.session, self.selected, self.highlighted = name, None, ()
            self._meta = results.meta
            self._scene_frame = SceneFrame(results.meta.space)
            self._frame_numbers = np.asarray(results.frame_numbers)
        if self.panel.session.value != name:
            set_value(self.panel.session, name)
        first = int(self._frame_numbers[0]) if self._frame_numbers.size else 0
        last = int(self._frame_numbers[-1]) if self._frame_numbers.size else 1
        self.panel.frame.min, self.panel.frame.max = first, max(last, first + 1)
        self._draw_static()
        self._look_at_space()
        self._select(None)
        if int(self.panel.frame.value) != first:
            set_value(self.panel.frame, first)  # fires on_update, which draws the frame
        else:
            self.request(first)

    def session_changed(self, name: str) -> None:
        self.panel.session.options = self._session_options()
        if name != self.session:
            if self.session is None:
                self.open(name)
            return
        try:
            self.state.workspace.path(name)
            has = self.state.workspace.has_results(name)
        except AppError:
            has = False
        if not has:
            self._clear()
            self.session = None
            return
        results = self.state.workspace.results(name)
        if results.meta is not self._meta:  # a new run: start over
            self.open(name)
        else:
            self.request(self.frame)

    def follow(self, edit: Edit, tracks: Tracks) -> None:
        """Keep the selection on its track through an identity edit (a relabel moves it to the new id)."""
        followed = followed_selection(edit, self.selected, tracks)
        if followed != self.selected:
            self._select(followed)

    def focus(self, frame: int, tracks: tuple[int, ...]) -> None:
        """Show ``frame`` with ``tracks`` highlighted (the review panel's flag), the first one selected."""
        self._playing.clear()
        self.highlighted = tuple(tracks)
        if tracks:
            self._select(int(tracks[0]))
        if int(self.panel.frame.value) != frame:
            set_value(self.panel.frame, frame)  # fires on_update, which draws the frame
        else:
            self.request(frame)

    def step(self, delta: int) -> None:
        if self._frame_numbers.size:
            lo, hi = int(self._frame_numbers[0]), int(self._frame_numbers[-1])
            set_value(self.panel.frame, int(np.clip(self.frame + delta, lo, hi)))

    def toggle_play(self) -> None:
        if self._playing.is_set():
            self._playing.clear()
            self.panel.play.label = "Play"
            return
        self._playing.set()
        self.panel.play.label = "Pause"
        threading.Thread(target=self._play, daemon=True, name=f"play-{self.client.client_id}").start()

    def _play(self) -> None:
        rate = self._meta.frame_rate if self._meta is not None else None
        fps = min(MAX_PLAY_FPS, float(rate or MAX_PLAY_FPS))
        while self._playing.is_set() and not self._closed and self._frame_numbers.size:
            started = time.monotonic()
            lo, hi = int(self._frame_numbers[0]), int(self._frame_numbers[-1])
            set_value(self.panel.frame, lo if self.frame >= hi else self.frame + 1)
            time.sleep(max(0.0, 1.0 / fps - (time.monotonic() - started)))

    def request(self, frame: int) -> None:
        """Draw ``frame`` now, or as soon as the current drawing ends (only the newest request is drawn)."""
        with self._draw_lock:
            self._want = int(frame)
            if self._busy:
                return
            self._busy = True
        try:
            while True:
                with self._draw_lock:
                    want, self._want = self._want, None
                    if want is None or self._closed:
                        self._busy = False
                        return
                self._draw(want)
                with self._draw_lock:
                    newer = self._want is not None
                # The views in the frustums follow once scrubbing pauses: while frames are asked for faster
                # than they are drawn, only the 3D content (skeletons, voxels, peaks) keeps up.
                if not newer:
                    self._draw_views()
        except BaseException:
            with self._draw_lock:
                self._busy = False
            raise

    def wait_idle(self, *, timeout: float) -> bool:
        """Whether drawing finished within ``timeout`` s (tests, benchmark: a request made while a drawing
        runs returns at once and is drawn by that drawing's thread)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self._draw_lock:
                if not self._busy:
                    return True
            time.sleep(0.01)
        return False

    # --- drawing -------------------------------------------------------------------------------------

    def _draw_static(self) -> None:
        """What stays over frames: the floor and the cameras."""
        scene, meta, sf = self.client.scene, self._meta, self._scene_frame
        assert sf is not None and meta is not None
        width, depth = sf.floor_size
        scene.add_grid("/vt/floor", width=width, height=depth, cell_size=0.5, section_size=1.0)
        for handle in self._frustums:
            handle.remove()
        self._frustums = []
        for v, cam in enumerate(meta.cameras):
            fov, aspect = frustum_shape(cam)
            wxyz, position = sf.camera_pose(cam)
            self._frustums.append(
                scene.add_camera_frustum(
                    f"/vt/cameras/{v}",
                    fov=fov,
                    aspect=aspect,
                    scale=0.45,
                    color=(60, 60, 60),
                    wxyz=wxyz,
                    position=position,
                )
            )
            scene.add_label(f"/vt/cameras/{v}/name", f"cam {cam.name}", position=(0.0, 0.0, 0.0))

    def _look_at_space(self) -> None:
        sf = self._scene_frame
        assert sf is not None
        w, d = sf.floor_size
        span = max(w, d)
        with contextlib.suppress(AssertionError):
            # Position first: setting the position carries the look-at point along with it.
            self.client.camera.position = np.array([0.0, -0.9 * span, 0.75 * span])
            self.client.camera.look_at = sf.center.astype(np.float64)

    def _draw(self, frame: int) -> None:
        name = self.session
        if name is None:
            return
        started = time.perf_counter()
        try:
            view, meta = self.state.frame(name, frame)
        except AppError as e:
            self.panel.status.content = f"_{e}_"
            return
        sf = self._scene_frame
        assert sf is not None
        show = self.panel.show()
        sk = skeletons(view, sf, selected=self.selected, highlighted=self.highlighted)
        self._drawn_ids, self._drawn_J = sk.ids, (view.joints.shape[1] if len(view) else 15)
        with self.client.atomic():
            self._joints.show(sk.joint_positions, sk.joint_scales, sk.joint_colors)
            if sk.bones.shape[0]:
                self.client.scene.add_line_segments(
                    "/vt/people/bones", sk.bones, sk.bone_colors, thickness=BONE_THICKNESS_M
                )
            else:
                self.client.scene.add_line_segments(
                    "/vt/people/bones", np.zeros((1, 2, 3), np.float32), (0, 0, 0), visible=False
                )
            self._person_labels.show(sk.labels, sk.label_positions)
            self._draw_voxels(view, sf, show.voxels, show.voxel_joint, show.voxel_min)
            self._draw_peaks(view, sf, show.peaks)
        self.frame = frame
        self._drawn_view = (view, meta, frame)
        self.frames_drawn += 1
        self.last_draw_ms = (time.perf_counter() - started) * 1000
        self.client.local_storage.set_item("voxeltrack.frame", f"{name}:{frame}")

    def _draw_views(self) -> None:
        if self._drawn_view is None:
            return
        started = time.perf_counter()
        view, meta, frame = self._drawn_view
        with self.client.atomic():
            self._draw_pictures(view, meta, frame, show=self.panel.show().pictures)
        self.last_views_ms = (time.perf_counter() - started) * 1000

    def _draw_voxels(self, view: FrameView, sf: SceneFrame, mode: str, joint: int | None, min_value: float) -> None:
        if mode == "off" or view.record.voxel_value.shape[0] == 0:
            self.client.scene.add_point_cloud("/vt/voxels", np.zeros((1, 3), np.float32), (0, 0, 0), visible=False)
            return
        cloud = voxel_cloud(view, sf, joint=joint, limit=self.state.settings.scene_max_voxels, min_value=min_value)
        points, colors = cloud.points, cloud.colors
        if points.shape[0] == 0:
            points, colors = np.zeros((1, 3), np.float16), np.zeros((1, 3), np.uint8)
        # Points in voxel units, placed by the node's scale and position; the point size is in voxels too.
        self.client.scene.add_point_cloud(
            "/vt/voxels",
            points,
            colors,
            point_size=VOXEL_POINT_SIZE,
            point_shape="square",
            scale=cloud.scale,
            position=cloud.offset,
        )

    def _draw_peaks(self, view: FrameView, sf: SceneFrame, show: bool) -> None:
        peaks = view.record.root_peaks
        k = peaks.shape[0] if show else 0
        positions = sf.points(peaks[:k])
        self._peaks.show(positions, np.full(k, PEAK_RADIUS_M, np.float32), peak_colors(view.record.root_scores[:k]))
        self._peak_labels.show(tuple(f"{v:.2f}" for v in view.record.root_scores[:k]), positions)

    def _draw_pictures(self, view: FrameView, meta: RunMeta, frame: int, *, show: bool) -> None:
        """Each camera's frustum shows the view (the session's picture where it has one) with every person's
        visible mask in its colour, so occlusion can be read per view."""
        name = self.session
        if not show or name is None:
            for handle in self._frustums:
                handle.image = None
            return
        sizes = tuple(c.image_size for c in meta.cameras)
        has_pictures = self.state.frame_images.available(name)
        for v, (cam, handle) in enumerate(zip(meta.cameras, self._frustums, strict=True)):
            rgba = overlay_rgba(view, v, sizes, selected=self.selected)
            picture = None
            if has_pictures:
                with contextlib.suppress(AppError):
                    picture = self.state.frame_images.image(name, cam.name, frame, width=PICTURE_WIDTH)[..., ::-1]
            # Without a picture the masks alone, at their own resolution (the frustum stretches them).
            w, h = (PICTURE_WIDTH, max(1, round(PICTURE_WIDTH * cam.image_size[1] / cam.image_size[0])))
            handle.image = blend(picture, rgba, (w, h) if picture is not None else (rgba.shape[1], rgba.shape[0]))

    def _clear(self) -> None:
        for handle in self._frustums:
            handle.remove()
        self._frustums = []
        for pool in (self._joints, self._peaks, self._person_labels, self._peak_labels):
            pool.clear()
        with contextlib.suppress(Exception):
            self.client.scene.reset()

    # --- selection -----------------------------------------------------------------------------------

    def _on_joint_click(self, event: viser.SceneNodePointerEvent) -> None:
        self._clicked(self._drawn_ids, self._drawn_J, event.instance_index)

    def _clicked(self, ids: np.ndarray, J: int, instance: int | None) -> None:
        if instance is None or not 0 <= instance // J < ids.shape[0]:
            return
        track = int(ids[instance // J])
        self.highlighted = ()
        self.panel.status.content = ""
        if track < 0:
            self.panel.status.content = "That pose is in no track (the tracker left it unassigned)."
            return
        self._select(track)
        self.request(self.frame)

    def _select(self, track: int | None) -> None:
        self.selected = track
        if track is None:
            self.panel.selection.content = SELECT_HINT
        else:
            frames = self.state.corrections.tracks(self.session).frames_of(track) if self.session else []
            span = f"frames {frames[0]}-{frames[-1]}, {len(frames)} in all" if len(frames) else "no frames"
            self.panel.selection.content = f"**Track #{track}** ({span}): edit it in the page's Tracks panel."
        self.client.local_storage.set_item("voxeltrack.selected", "" if track is None else str(track))

    def close(self) -> None:
        self._closed = True
        self._playing.clear()
