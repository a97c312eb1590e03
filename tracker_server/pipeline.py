"""The tracker pipeline: BGR frames in, frame and calibration packets out.

    calibrate (whole image, label by layout; fit the head model; find the eyes) ->
    track (search regions, reference markers first) -> head pose (head model) ->
    rectify (in 3-D with the pose, or the homography onto the calibration quad) ->
    smooth (causal) -> normalise (design.md) -> quantise -> protocol.FramePacket;
    the eyes measured where the head's motion puts them (vision/eyes.py)

Pure: no clocks, sockets or windows; the caller passes each frame's timestamp.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

import protocol
from protocol.frame import GAZE_MAX, GAZE_SCALE, OPENNESS_SCALE, Eyes, EyeState, FramePacket, HeadPose
from protocol.layout import EXPRESSION, N_MARKERS, REFERENCE, DegenerateFace, FaceMetrics, normalise
from tracker_server import TRACKER_NAME, __version__
from tracker_server.capture.frames import CameraFrame, FrameError, RegionDecoder
from tracker_server.config import TrackerConfig
from tracker_server.vision import colour_calibration, colour_policy, kernels, rectification
from tracker_server.vision.calibration import Calibration, CalibrationFailed
from tracker_server.vision.eyes import EyeReading, EyesUnavailable, EyeTracker, calibrate_eyes
from tracker_server.vision.head_model import Camera, HeadModel, fit_average
from tracker_server.vision.head_pose import POSE_POINTS, POSE_WEIGHTS, ModelPose, PoseQuality, PoseSmoother
from tracker_server.vision.labelling import population_model
from tracker_server.vision.model_refinement import BackgroundRefinement, Refiner
from tracker_server.vision.reacquisition import reacquire
from tracker_server.vision.rigid_texture import MIN_ANCHORS, RigidTexture
from tracker_server.vision.segmentation import ColourBounds, bead_radii, refine_centres
from tracker_server.vision.smoothing import Smoother, make_smoother
from tracker_server.vision.tracking import MarkerTracker, TrackResult
from tracker_server.vision.waiting import waiting_message

log = logging.getLogger(__name__)
EXPR = list(EXPRESSION)
_EXPR = np.array(EXPRESSION)
# Bead-minus-surroundings contrast (grey levels along the colour axis) below which pixels
# are not weighed by colour for sub-pixel centres (the threshold centroid is kept).
MIN_CENTRE_CONTRAST = 20.0
_REF = list(REFERENCE)
_REF_A = np.array(REFERENCE)
_IS_REF = np.isin(np.arange(N_MARKERS), REFERENCE)
_BROWS = np.array([2, 3, 4, 5, 6, 7])


@dataclass(frozen=True)
class FrameResult:
    """What one frame produced (fields in docs/tracker.md).

    Attributes
    ----------
    index : int
        Frame number since the pipeline started.
    status : str
        ``"calibrated" | "tracked" | "dropped" | "searching"``.
    markers : ndarray, shape (14, 2)
        Image px, NaN where unknown.
    predicted : ndarray of bool, shape (14,)
    params : ndarray, shape (14, 2) or None
        As a client decodes them (after quantisation), NaN rows for reference markers.
    packet : protocol.FramePacket or None
    new_calibration : protocol.CalibrationPacket or None
    reason : str
        Why dropped or searching, "" otherwise.
    regions : tuple
        Search regions used (debug drawing), may be empty.
    head_pose : protocol.HeadPose or None
    eyes : tuple or None
        ``(right, left)`` :class:`vision.eyes.EyeReading` (None for an eye not measured
        this frame), or None when the eyes are not measured at all (no face tracked,
        or none found at calibration: :attr:`Pipeline.eyes_reason` says why).
    pose_quality : float or None
        How far the head pose can be trusted, 0..1 (docs/tracker.md); None without a pose.
    pose_unsure : bool
        The pose is not to be followed (a reference bead predicted too long, an implausible
        fit): receivers hold the head still.
    """

    index: int
    status: str
    markers: np.ndarray
    predicted: np.ndarray
    params: np.ndarray | None
    packet: FramePacket | None
    new_calibration: protocol.CalibrationPacket | None
    reason: str
    regions: tuple = ()
    head_pose: HeadPose | None = None
    eyes: tuple[EyeReading | None, EyeReading | None] | None = None
    pose_quality: float | None = None
    pose_unsure: bool = False


class Pipeline:
    """Stateful tracker over a sequence of frames.

    Parameters
    ----------
    config : TrackerConfig, optional
    session_id : bytes, optional
        8 bytes for the calibration packets (random by default).
    head_pose : bool
        Attach the head pose block to frame packets. Without it and with the
        homography rectification the head model is skipped altogether (and a
        lost reference bead drops the frame instead of being predicted).
    fps : float
        Nominal frame rate (the smoother's time constant).
    realtime : bool
        Live frames: the head model's refinement, solved on its own thread, is taken up a
        fixed number of frames after its key frames as offline, but never waited for: a
        stage not solved by then (a starved CPU) is taken up when ready, counted and logged.
        Offline (the default) waits there, so the same video always gives the same output.
    """

    def __init__(
        self,
        config: TrackerConfig | None = None,
        *,
        session_id: bytes | None = None,
        head_pose: bool = True,
        fps: float = 30.0,
        compiled: bool | None = None,
        realtime: bool = False,
    ):
        self.config = config or TrackerConfig()
        # the compiled kernels (vision/kernels.py) whenever numba is there; False: the
        # array version throughout (what the benchmarks compare against)
        self.compiled = kernels.AVAILABLE if compiled is None else compiled and kernels.AVAILABLE
        self.session_id = session_id or os.urandom(8)
        self.with_head_pose = head_pose
        self.fps = fps
        self.realtime = realtime
        self.bounds = ColourBounds(_hsv(self.config.hsv_low), _hsv(self.config.hsv_high))
        self.learned_bounds: ColourBounds | None = None
        self.calibration: protocol.CalibrationPacket | None = None
        self.cal: Calibration | None = None
        self.tracker: MarkerTracker | None = None
        self.index = 0
        self.seq = 0
        self.epoch = -1
        self.searching = False
        self._recalibrate = False
        self._colour_warning: str | None = None
        self.smoother = self._new_smoother()
        self.regions = RegionDecoder()  # camera frames: decode around the search regions only
        self.damaged = 0  # camera frames whose bytes were damaged: dropped, never tracked
        self.refinement_late = 0  # live head model stages not solved by their frame
        population_model()  # learned once per process, here rather than on the first frame
        kernels.warm(announce=log.warning)  # compiled or loaded once per process, here too
        # set by each calibration: the head model, the pose tracked with it, its refinement
        self.model: HeadModel | None = None
        self.pose: ModelPose | None = None
        self.refiner: BackgroundRefinement | None = None
        self.pose_quality = PoseQuality(fps)
        self.texture: RigidTexture | None = None  # the nose's rigid texture, for the pose
        self._use_model = False
        self._maxima = np.zeros((N_MARKERS, 2))
        self.pose_smoother = PoseSmoother()
        # set by each calibration: the eyes' tracker, or None and why they are not measured
        self.eyes: EyeTracker | None = None
        self.eyes_reason = "not calibrated yet"
        self._eyes_cal: tuple[EyeReading | None, EyeReading | None] | None = None
        self._held_pose: HeadPose | None = None  # the last sure pose, sent while unsure
        self._sure_state: tuple[np.ndarray, np.ndarray] = (np.eye(3), np.zeros(3))  # its R, tvec

    def camera(self, size: tuple[int, int]) -> Camera:
        """The camera intrinsics for frames of ``size`` (w, h): the config's, or the default."""
        c = self.config.camera
        if not c:
            return Camera.default(size)
        cam = Camera(c["fx"], c["fy"], c["cx"], c["cy"], tuple(c.get("distortion", ())))
        return cam.for_size(size, c.get("image_size"))

    def _new_smoother(self) -> Smoother:
        c = self.config
        return make_smoother(
            c.smoothing,
            self.fps,
            min_cutoff=c.one_euro_min_cutoff,
            beta=c.one_euro_beta,
            sigma=c.half_gaussian_sigma,
        )

    def request_recalibration(self) -> None:
        """Re-calibrate on the next frame (the performer is neutral and frontal); epoch + 1."""
        self._recalibrate = True

    def bead_colour(self) -> ColourBounds:
        """The bead colour the pipeline tracks with: the config's bounds until a calibration
        learns others from its frame (:attr:`learned_bounds`), then those. What a config
        written at calibration keeps (``serve --write-config``)."""
        return self.bounds

    # ------------------------------------------------------------------------------

    def process(self, image_bgr: np.ndarray | CameraFrame, t_us: int) -> FrameResult:
        """Track one frame.

        Parameters
        ----------
        image_bgr : ndarray, shape (h, w, 3), uint8, or a camera frame
            A frame of :mod:`tracker_server.capture.frames` is decoded only as far as
            needed: whole to calibrate or search, only around the search
            regions while tracking.
        t_us : int
            Capture time, microseconds.
        """
        if not isinstance(image_bgr, np.ndarray):
            size = image_bgr.size
            if (
                self.cal is None
                or self.calibration is None
                or self._recalibrate
                or self.searching
                or size is None
                or tuple(self.calibration.image_size) != tuple(size)
            ):
                try:
                    full = image_bgr.full()
                except FrameError as e:
                    return self.damaged_frame(e)
                return self.process(full, t_us)
            i = self.index
            try:
                result = self._track(image_bgr, t_us, i)
            except FrameError as e:  # raised before the tracker saw a pixel: its state is as it was
                return self.damaged_frame(e)
            self.index += 1
            return result
        img = np.ascontiguousarray(image_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"expected an (h, w, 3) uint8 BGR image, got {img.shape} {img.dtype}")
        i = self.index
        self.index += 1
        if self.calibration is not None and tuple(self.calibration.image_size) != (
            img.shape[1],
            img.shape[0],
        ):
            self._recalibrate = True  # another camera or resolution: the old calibration is void
        if self.cal is None or self._recalibrate:
            return self._calibrate(img, t_us, i)
        if self.searching:
            return self._search(img, t_us, i)
        return self._track(img, t_us, i)

    def damaged_frame(self, e: FrameError) -> FrameResult:
        """A camera frame whose bytes are damaged: not tracked (its pixels would move the
        beads), counted, and reported as a dropped frame."""
        self.damaged += 1
        i = self.index
        self.index += 1
        return self._result(i, "dropped", reason=f"damaged camera frame: {e}")

    def _result(
        self,
        i: int,
        status: str,
        markers: np.ndarray | None = None,
        predicted: np.ndarray | None = None,
        reason: str = "",
        **kw,
    ) -> FrameResult:
        m = np.full((N_MARKERS, 2), np.nan) if markers is None else markers
        p = np.zeros(N_MARKERS, bool) if predicted is None else predicted
        kw.setdefault("params", None)
        kw.setdefault("packet", None)
        kw.setdefault("new_calibration", None)
        return FrameResult(i, status, m, p, reason=reason, **kw)

    def _calibrate(self, img: np.ndarray, t_us: int, i: int) -> FrameResult:
        h, w = img.shape[:2]
        try:
            found = self._find_calibration(img)
        except CalibrationFailed as e:
            return self._result(i, "searching", reason=waiting_message(str(e)))
        self._recalibrate = False
        cal, bounds = found.calibration, found.bounds
        if found.learned and (bounds.low, bounds.high) != (self.bounds.low, self.bounds.high):
            log.info(
                "learned bead colour: hsv_low = %s, hsv_high = %s (keep these in the "
                "[markers] section of a config, or use serve --write-config FILE)",
                list(bounds.low),
                list(bounds.high),
            )
        axis: np.ndarray | None = None
        if self.config.centres == "colour":
            axis, contrast = colour_calibration.centre_axis(img, cal.neutral, cal.extent)
            if contrast < MIN_CENTRE_CONTRAST:
                axis = None  # too faint to weigh pixels by: keep the threshold centroids
            else:
                neutral = refine_centres(
                    img, cal.neutral, bead_radii(cal.extent), axis, compiled=self.compiled
                )
                try:
                    cal = replace(cal, neutral=neutral, metrics=FaceMetrics.from_neutral(neutral))
                except DegenerateFace:
                    axis = None
        self.cal, self.bounds = cal, bounds
        self.epoch += 1
        self._find_eyes(img, cal)
        self.calibration = protocol.CalibrationPacket.from_neutral(
            self.session_id,
            self.epoch,
            (w, h),
            cal.neutral,
            tracker=TRACKER_NAME,
            tracker_version=__version__,
            time_base_us=int(t_us),
        )
        self.tracker = MarkerTracker(
            cal, bounds, (w, h), self.config.min_quality, axis=axis, compiled=self.compiled
        )
        self.model = fit_average(cal.neutral, self.camera((w, h)), bool(self.config.camera))
        self.texture = None
        if self._texture_wanted():
            texture = RigidTexture(img, cal.neutral, self.model, compiled=self.compiled)
            self.texture = texture if texture.usable else None
        self.pose = ModelPose(self.model)
        self.pose.compiled = self.compiled
        self.refiner = (
            BackgroundRefinement(
                Refiner(self.model, self.fps, points=POSE_POINTS, weights=POSE_WEIGHTS),
                self.fps,
                realtime=self.realtime,
            )
            if self.config.refine_model
            else None
        )
        self.pose_smoother.reset()
        self._held_pose = None
        self.pose_quality.reset(cal.metrics.face_width)
        self._use_model = self.with_head_pose or self.config.rectification == "model"
        # one lost reference bead is placed by the head model (which needs the pose every frame)
        self.tracker.predict_reference = self._predict_reference if self._use_model else None
        self._maxima = self.calibration.maxima_array()
        self.searching = False
        self.smoother = self._new_smoother()
        rect = cal.neutral.copy()
        self._smooth(rect, np.zeros(N_MARKERS, bool))
        params = np.zeros((N_MARKERS, 2))
        params[list(REFERENCE)] = np.nan
        pose = HeadPose() if self.with_head_pose else None
        return self._emit(
            i,
            "calibrated",
            cal.neutral.copy(),
            np.zeros(N_MARKERS, bool),
            params,
            t_us,
            pose,
            new_calibration=self.calibration,
            eyes=self._eyes_at_calibration(img),
            pose_quality=1.0 if pose is not None else None,
        )

    def _eyes_at_calibration(self, img: np.ndarray) -> tuple[EyeReading | None, EyeReading | None] | None:
        """The eyes measured in the calibration frame, kept as their look at calibration (how
        far they move from it loosens the nose's bridge anchor in the pose)."""
        eyes = self._measure_eyes(img, np.eye(3))
        self._eyes_cal = eyes
        return eyes

    def _find_eyes(self, img: np.ndarray, cal: Calibration) -> None:
        """The eyes of this calibration (config ``eyes``), or why there are none."""
        self.eyes = None
        if not self.config.eyes:
            self.eyes_reason = "off in the config"
            return
        try:
            self.eyes = EyeTracker(
                calibrate_eyes(img, cal.neutral, bead_radii(cal.extent)), compiled=self.compiled
            )
            self.eyes_reason = ""
        except EyesUnavailable as e:
            self.eyes_reason = str(e)
            log.warning("the eyes are not measured this session: %s", e)

    def _measure_eyes(self, img, Hinv: np.ndarray) -> tuple[EyeReading | None, EyeReading | None] | None:
        """Both eyes where the head's motion ``Hinv`` (calibration -> this frame) puts them;
        ``img`` an image, or a camera frame decoded in part (the eyes' areas are added)."""
        if self.eyes is None:
            return None
        if not isinstance(img, np.ndarray):
            img = self.regions.pixels(img, self.eyes.boxes(Hinv))
        return self.eyes.measure(kernels.frozen(img) if self.compiled else img, Hinv)

    def _texture_wanted(self) -> bool:
        return self.config.pose_texture and (self.with_head_pose or self.config.rectification == "model")

    def _find_calibration(self, img: np.ndarray) -> colour_policy.Found:
        """Label the beads and choose the colour to track them with
        (:func:`colour_policy.find_calibration`); a colour that cannot be told from the
        skin or lips is said once on stderr, and every searching frame says why."""
        try:
            found = colour_policy.find_calibration(img, self.bounds, auto_colour=self.config.auto_colour)
        except colour_policy.ColourRefused as e:
            self._warn_colour(str(e))
            raise
        if found.learned:
            self.learned_bounds = found.bounds
        return found

    def _warn_colour(self, message: str) -> None:
        if message != self._colour_warning:
            log.warning("%s", message)
            self._colour_warning = message

    def _calibrated(self) -> tuple[Calibration, MarkerTracker, HeadModel, ModelPose]:
        """The current calibration's state (there is one whenever a frame is tracked or searched)."""
        if self.cal is None or self.tracker is None or self.model is None or self.pose is None:
            raise RuntimeError("the pipeline tracks only after a calibration")
        return self.cal, self.tracker, self.model, self.pose

    def _search(self, img: np.ndarray, t_us: int, i: int) -> FrameResult:
        cal, tracker, _, pose = self._calibrated()
        pos, reason = reacquire(img, self.bounds, cal, tracker.search_window, tracker.step)
        if pos is None:
            return self._result(i, "searching", reason=reason)
        try:
            H = rectification.homography(np.nan_to_num(pos), cal.neutral)
        except rectification.DegenerateQuad as e:
            # Labels that fold the reference beads are a wrong match, not the face: keep searching.
            return self._result(
                i, "searching", reason=f"searching: beads found but not in a face's shape ({e})"
            )
        miss = ~np.isfinite(pos[:, 0])
        pos[miss] = rectification.apply(np.linalg.inv(H), cal.neutral[miss])
        tracker.reset(pos, H, miss)
        self.searching = False
        self.smoother.reset()
        pose.lost_track()
        self.pose_smoother.reset()
        return self._track(img, t_us, i)

    def _track(self, img: np.ndarray | CameraFrame, t_us: int, i: int) -> FrameResult:
        cal, tracker, model, model_pose = self._calibrated()
        tex = self.texture
        guess = None
        if tex is not None:
            guess = model_pose.project_points(tex.points)
        if isinstance(img, np.ndarray):
            r: TrackResult = tracker.track(img)
            frame_img: np.ndarray | None = img
        else:
            # decoded with the search: the eyes where they were, grown by the head's last
            # move, and the nose's texture where the head model puts it
            grow = 2.0 + 0.05 * (img.size or (0, 0))[1]
            extra = list(self.eyes.boxes(tracker.last_Hinv, grow)) if self.eyes else []
            if guess is not None and tex is not None:
                extra.append(tex.area(guess))
            r, frame_img = self._track_in_part(tracker, img, extra)
        if r.status == "dropped":
            model_pose.lost()
            self.pose_quality.lost()
            if tracker.drops > self.config.max_dropped:
                if self.config.auto_reinit:
                    self.searching = True
                else:
                    self._recalibrate = True
                return self._result(i, "searching", r.markers, reason=r.reason, regions=tuple(r.regions))
            return self._result(i, "dropped", r.markers, reason=r.reason, regions=tuple(r.regions))
        rectified = r.rectified
        assert rectified is not None, "a tracked frame has its rectified positions"
        if not self._use_model:
            # no head pose wanted and the homography rectifies: the head model is not needed
            rect = self._smooth(rectified, r.predicted)
            return self._emit_tracked(i, r, normalise(rect, cal.neutral, self._maxima), t_us, None, img)
        cam = model.camera
        und = cam.undistort(r.markers) if cam.distortion else r.markers
        ref = und[_REF_A]
        measured = ~r.predicted[_REF_A]
        texture = None
        if guess is not None and tex is not None and frame_img is not None and measured.sum() >= 3:
            pts, found = tex.track(frame_img, guess)
            if found.sum() >= MIN_ANCHORS:
                texture = (tex.points, cam.undistort(pts) if cam.distortion else pts, found, tex.near_eyes)
        brows = (und[_BROWS], ~r.predicted[_BROWS])
        R, t, fit_rms = model_pose.estimate(ref, measured, texture=texture, brows=brows)
        if self.config.rectification == "model":
            rectified = rectification.model_rectify(model, R, t, r.markers, compiled=self.compiled)
            keep = r.predicted | _IS_REF
            rectified[keep] = cal.neutral[keep]
        if self.refiner is not None and not self.refiner.done:
            expression = 0.0
            if self.refiner.wants_frames:
                # how far the face is from neutral: a key frame that holds an expression
                # would teach the model that motion as rigid
                e = normalise(rectified, cal.neutral, self._maxima)
                expression = float(np.nanmax(np.abs(e))) if np.isfinite(e).any() else 0.0
            late = self.refiner.late
            refined = self.refiner.step(
                und, r.predicted, model_pose.R, model_pose.tvec, model_pose.C, expression
            )
            if self.refiner.late > late:
                self.refinement_late += 1
                log.warning(
                    "head model refinement: a stage was not solved %d frames after its key frames "
                    "(%d so far); it is taken up when ready, so from here this run differs from "
                    "an offline track of the same video (something takes this machine's CPU)",
                    self.refiner.lag,
                    self.refiner.late,
                )
            if refined is not None:
                self.model = refined
                model_pose.set_model(refined)
        # the expression this frame, for the next frame's pose: how much to trust each bead
        e = rectified - cal.neutral
        e[r.predicted] = np.nan
        model_pose.expression_px = e
        rect = self._smooth(rectified, r.predicted)
        params = normalise(rect, cal.neutral, self._maxima)
        if not self.with_head_pose:
            return self._emit_tracked(i, r, params, t_us, None, img)
        raw = model_pose.head_pose(R, t, ref, measured)
        quality, unsure = self.pose_quality(raw, measured, fit_rms)
        if unsure and self._held_pose is not None:
            # an angle the tracker doubts is not sent as if it were sure: the last sure pose,
            # flagged, and the filter keeps its state for when the pose is sure again. The
            # next frame's pose starts from the last sure one too, not from where a wrong
            # bead pulled this one.
            pose = self._held_pose
            model_pose.R, model_pose.tvec = self._sure_state[0].copy(), self._sure_state[1].copy()
            model_pose.lost()
        else:
            pose = self._held_pose = self.pose_smoother(raw)
            self._sure_state = (model_pose.R.copy(), model_pose.tvec.copy())
        return self._emit_tracked(i, r, params, t_us, pose, img, pose_quality=quality, pose_unsure=unsure)

    def _track_in_part(
        self, tracker: MarkerTracker, frame: CameraFrame, extra: Sequence[tuple[int, int, int, int]]
    ) -> tuple[TrackResult, np.ndarray]:
        """Track a camera frame decoded only where the tracker asks (and ``extra``); tracked
        again on the whole frame when it read beyond that. Returns the result and the image."""
        image, valid = self.regions.decode(frame, tracker.region_request().areas, extra)
        if valid is None:
            return tracker.track(image), image
        r = tracker.track_decoded(image, valid)
        if r is None:  # the tracker put its state back
            image = self.regions.retry(frame)
            r = tracker.track(image)
        return r, image

    def _emit_tracked(self, i, r: TrackResult, params, t_us, pose, img, **kw) -> FrameResult:
        """A tracked frame's result, with its eyes measured where its head motion puts them."""
        eyes = None
        if self.eyes is not None and r.H is not None and self.tracker is not None:
            eyes = self._measure_eyes(img, self.tracker.last_Hinv)  # this frame's: r.H inverted
        if self.pose is not None:
            self.pose.eyes_moved = _eyes_moved(eyes, self._eyes_cal)
        return self._emit(
            i,
            "tracked",
            r.markers,
            r.predicted,
            params,
            t_us,
            pose,
            regions=tuple(r.regions),
            eyes=eyes,
            **kw,
        )

    def _predict_reference(self, markers: np.ndarray, k: int) -> np.ndarray | None:
        """Where the lost reference bead ``k`` is, (x, y) image px, from the other three and
        the head model; None when the three do not give a pose close to the last one (the
        frame is dropped). ``markers`` is the (14, 2) image positions."""
        _, _, model, pose = self._calibrated()
        m = np.array([j != k for j in _REF])
        und = model.camera.undistort(markers[_REF])
        try:
            R, t, _ = pose.estimate(np.nan_to_num(und), m, commit=False)
        except ValueError:
            return None
        turn = np.degrees(np.arccos(np.clip((np.trace(pose.R.T @ R) - 1) / 2, -1, 1)))
        if not np.isfinite(turn) or turn > 10.0:
            return None
        X = (model.points[[k]] - pose.C) @ R.T + pose.C + t
        return rectification._project(model.camera, X)[0]

    def _smooth(self, rectified: np.ndarray, predicted: np.ndarray) -> np.ndarray:
        """Smooth the expression markers' rectified positions (face-width units); predicted
        markers keep their prediction exactly and restart their filter."""
        cal, _, _, _ = self._calibrated()
        fw = cal.metrics.face_width
        r = rectified[_EXPR]
        x = r / fw
        pred = predicted[_EXPR]
        if pred.any():
            x[pred] = np.nan
        y = self.smoother(x)
        out = rectified.copy()
        out[_EXPR] = np.where(np.isnan(y), r, y * fw)
        return out

    def _emit(
        self,
        i: int,
        status: str,
        markers: np.ndarray,
        predicted: np.ndarray,
        params: np.ndarray,
        t_us: int,
        pose: HeadPose | None,
        **kw,
    ) -> FrameResult:
        if pose is not None:
            pose = _clamp_pose(pose)
        eyes = kw.get("eyes")
        # an unsure pose is still sent, flagged (POSE_UNSURE): receivers hold the head still
        unsure = pose is not None and bool(kw.get("pose_unsure", False))
        pkt = FramePacket.from_params(
            self.seq,
            int(t_us),
            self.epoch,
            params,
            predicted,
            pose,
            eyes=_wire_eyes(eyes),
            pose_unsure=unsure,
        )
        self.seq += 1
        return self._result(
            i, status, markers, predicted, params=pkt.params_array(), packet=pkt, head_pose=pose, **kw
        )


def _wire_eyes(eyes) -> Eyes | None:
    """The frame packet's eyes block of ``(right, left)`` readings, in the block's steps (so
    what outputs and recordings are given is what a client decodes): None (no block)
    when neither eye was measured."""
    if eyes is None:
        return None
    right, left = eyes
    if right is None and left is None:
        return None
    return Eyes(_wire_eye(right), _wire_eye(left))


def _wire_eye(e: EyeReading | None) -> EyeState | None:
    if e is None:
        return None
    g = e.gaze
    return EyeState(
        round(e.openness * OPENNESS_SCALE) / OPENNESS_SCALE,
        None if g is None else (_wire_angle(g[0]), _wire_angle(g[1])),
    )


def _wire_angle(a: float) -> float:
    a = -GAZE_MAX if a < -GAZE_MAX else GAZE_MAX if a > GAZE_MAX else float(a)
    return round(a * GAZE_SCALE) / GAZE_SCALE


def _hsv(value: Sequence[int]) -> tuple[int, int, int]:
    """An OpenCV HSV triple (H, S, V) from the config's list or tuple."""
    h, s, v = value
    return (h, s, v)


def _eyes_moved(eyes, at_calibration) -> float:
    """How far the eyes look and open unlike at calibration: the largest of each eye's iris
    displacement (half eye widths) and its closing (openness lost), over the eyes measured
    both now and then; 0 when none is (nothing known is not a move)."""
    if not eyes or not at_calibration:
        return 0.0
    m = 0.0
    for now, then in zip(eyes, at_calibration):
        if now is None or then is None:
            continue
        m = max(m, then.openness - now.openness)
        if now.iris is not None and then.iris is not None:
            m = max(m, math.hypot(now.iris[0] - then.iris[0], now.iris[1] - then.iris[1]))
    return m


def _clamp_pose(p: HeadPose) -> HeadPose:
    """Keep the pose inside the wire ranges (a wild estimate must not kill the frame)."""

    def c(v, lo, hi):
        return lo if v < lo else hi if v > hi else float(v)

    return HeadPose(
        c(p.yaw, -180, 180),
        c(p.pitch, -180, 180),
        c(p.roll, -180, 180),
        c(p.x, -3276, 3276),
        c(p.y, -3276, 3276),
        c(p.scale, 1e-4, 6.5),
    )
