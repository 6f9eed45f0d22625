"""Rerun recordings of missions: the robot, the object, the estimate and the goal in one
3D scene referenced to the world, and per interaction σ, P(success), recommendation,
outcome and failure mode, laid out by the blueprint of `rerun_blueprint`.

Frames. Every 3D entity resolves to the world frame ``tf#/world`` (rerun's implicit frame
of the ``/world`` entity; `rerun_blueprint.WORLD_FRAME`). The Panda's URDF loader puts
its links in named frames (``panda_link0`` … ``panda_hand``, joints as parent/child
Transform3D); a static Transform3D at ``world/robot/base`` makes ``panda_link0`` a child
of ``tf#/world`` with `T_WORLD_PANDA_BASE` (identity: the simulator loads the base link
frame at the world origin, producers/world.py). Without it the robot and the task
objects are two trees a 3D view cannot show together.

Entities (metres, quaternions x y z w; colours by outcome: blue/grey while the
interaction runs, green on success, red on failure):

    world/robot/...                 the Panda (pybullet_data franka_panda/panda.urdf, rerun's
                                    built-in URDF loader, static)
    world/robot/base                static Transform3D panda_link0 → tf#/world
    world/robot/joints/<joint>      joint Transform3D per trajectory sample (rerun.urdf)
    world/object (+ /housing, /flange)    the true part (orange; the flanged stand-in of
                                    producers/task.py, `PART_SHAPES_M`), pose per trajectory sample
    world/estimate (+ /housing, /flange)  the estimated pose ξ̂₀ as a ghost, by outcome
    world/target                    desired pose ξ_d (axes); /housing, /flange: the part at
                                    the goal (wireframe, by outcome); /acceptance: disc of
                                    radius f_a threshold on the ground under it, by outcome
    world/verdict                   a point beside the goal labelled with the verdict
                                    ("SUCCESS · f_a 1.6 cm", "FAILURE: missed grasp · …")
    world/object/label, world/estimate/label   "true object" / "estimate" labels
    world/grasp, world/place        grasp frame (= ξ̂₀, where the arm aims) and planned place
                                    frame (ξ̂₀ ξ₀⁻¹ ξ_d), as axes
    metrics/sigma_mm/{x,y,z}        σ translation per interaction (mm)
    metrics/sigma_mrad/{roll,pitch,yaw}  σ rotation per interaction (mrad)
    metrics/p_success/<name>        one line per probability column of the prediction
                                    (``p_success``, the published probability → ``published``,
                                    ``p_success_gnb``, the paper's GNB → ``gnb``,
                                    ``p_success_calibrated`` → ``calibrated``, any other
                                    ``p_success_<x>`` (the experts) → ``<x>``; absent ones are
                                    simply not drawn)
    metrics/p_success/outcome_success, …/outcome_failure   outcome markers at 1 and 0
    metrics/running/{accuracy,brier,calibration_error_last100}  per interaction, of
                                    ``p_success`` (NaN-free rows only)
    interaction/current             markdown: σ, P(failure), recommendation, outcome,
                                    failure mode, f_a distance of the interaction
    log/interactions                one text line per interaction
    mission                         what the recording holds

Timelines: ``interaction`` (sequence = interaction_id) on everything, the blueprint's
default; ``sim_time`` (duration, s) on a mission sim clock: interaction i starts where the
previous recorded trajectory ended (+0.5 s), and its samples sit at start + t_s, so the
clock is monotonic across a mission while ``t_s`` within an interaction is kept as
recorded. With one interaction, sim_time equals t_s. What is known at the start of an
interaction (estimate, σ, prediction, goal) sits at its start; the outcome, its colours
and the verdict at its end, so on ``sim_time`` the scene shows the task running, and on
``interaction`` each step shows an interaction's end state.

`RerunLogger` logs live events one at a time (`log_detection`, `log_prediction`,
`log_outcome`, `log_trajectory`); `record_mission` replays a stored mission in bulk with
``send_columns`` (one call per entity, not one ``log`` per sample).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from imrisk.schemas import SIGMA_NAMES
from imrisk.schemas.errors import ConfigError, StoreError
from imrisk.storage.catalog import retrying

from .rerun_blueprint import WORLD_FRAME, blueprint

__all__ = ["RerunLogger", "RecordStats", "record_mission", "panda_urdf_path", "open_recording", "has_display",
           "THRESHOLD_M", "T_WORLD_PANDA_BASE", "PART_SHAPES_M", "part_shapes", "probability_series"]

THRESHOLD_M = 0.05
T_WORLD_PANDA_BASE = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)  # producers/world.py: base link frame at the origin
_GAP_S = 0.5
_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
_FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")

# colours (RGBA): the truth is orange; the ghost and the goal are painted by outcome
TRUE_RGBA = (235, 150, 45, 255)
GHOST_RGBA = {None: (80, 160, 255, 120), True: (60, 210, 100, 130), False: (235, 60, 60, 150)}
GOAL_RGBA = {None: (210, 210, 210, 255), True: (60, 210, 100, 255), False: (235, 60, 60, 255)}
ACCEPT_RGBA = {None: (210, 210, 210, 90), True: (60, 210, 100, 120), False: (235, 60, 60, 120)}
VERDICT_OFFSET_M = (0.0, -0.14, 0.0)  # the verdict label: beside the goal, on the camera's side
_AXIS_RGBA = {"x": (230, 80, 80, 255), "y": (80, 200, 90, 255), "z": (90, 140, 255, 255),
              "roll": (230, 80, 80, 255), "pitch": (80, 200, 90, 255), "yaw": (90, 140, 255, 255)}
_SIGMA_AXES = {"sigma_x_m": ("sigma_mm", "x", "σx [mm]"), "sigma_y_m": ("sigma_mm", "y", "σy [mm]"),
               "sigma_z_m": ("sigma_mm", "z", "σz [mm]"), "sigma_roll_rad": ("sigma_mrad", "roll", "σroll [mrad]"),
               "sigma_pitch_rad": ("sigma_mrad", "pitch", "σpitch [mrad]"),
               "sigma_yaw_rad": ("sigma_mrad", "yaw", "σyaw [mrad]")}
_P_LABELS = {"gnb": "GNB (paper)", "calibrated": "calibrated", "published": "published"}
_P_RGBA = {"gnb": (240, 200, 60, 255), "calibrated": (120, 200, 255, 255), "published": (255, 255, 255, 255)}


# `part_shapes(imrisk.producers.task.FLANGE_PART)` (analysis may not import producers: the
# folders import one way); tests/test_rerun_replay.py asserts that the two agree
PART_SHAPES_M = {"housing_center": [-0.025284, 0.0, -0.001945], "housing_length": 0.045, "housing_radius": 0.035,
                 "flange_center": [0.039716, 0.0, 0.003055], "flange_half_sizes": [0.035, 0.0225, 0.0175],
                 "ground_below_com": [0.0, 0.0, 0.020555], "label_low": [-0.025284, 0.0, -0.044445],
                 "label_high": [-0.025284, 0.0, -0.114445]}


def probability_series(column: str) -> tuple[str, str]:
    """(entity leaf, legend label) of a prediction's probability column ``p_success[_x]``."""
    # schema v2: ``p_success`` is the published probability, ``p_success_gnb`` the paper's GNB
    leaf = "published" if column == "p_success" else column.removeprefix("p_success_")
    return leaf, _P_LABELS.get(leaf, leaf)


def panda_urdf_path() -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_recording(target: str, *, application_id: str = "imrisk", recording_id: str | None = None):
    """A RecordingStream for ``save:FILE``, ``spawn`` or ``connect[:ADDR]``, with the imrisk
    blueprint (`rerun_blueprint.blueprint`) sent first, made active and default.

    ``spawn`` needs a display; headless it raises ConfigError (record to a file instead)."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if target.startswith("save:"):
        path = Path(target[5:])
        if not target[5:]:
            raise ConfigError("save:FILE needs a file name", reason="bad_argument", field="rerun", value=target)
        path.parent.mkdir(parents=True, exist_ok=True)
        rec.save(str(path))
    elif target == "spawn":
        if not has_display():
            raise ConfigError("no display here (headless: neither DISPLAY nor WAYLAND_DISPLAY is set); record with "
                              "save:FILE and open the .rrd in a rerun viewer elsewhere", reason="no_display",
                              field="rerun", value=target)
        rec.spawn()
    elif target == "connect" or target.startswith("connect:"):
        rec.connect_grpc(target[8:] or None)
    else:
        raise ConfigError("expected save:FILE, spawn or connect[:ADDR]", reason="bad_argument", field="rerun", value=target)
    rec.send_blueprint(blueprint(), make_active=True, make_default=True)
    return rec


# ----------------------------------------------------------------------------- pose helpers

def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return _qmul(_qmul(q, np.concatenate([v, np.zeros(v.shape[:-1] + (1,))], axis=-1)), _qconj(q))[..., :3]


def _planned_place(est: np.ndarray, true: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """ξ̂₀ · ξ₀⁻¹ · ξ_d for (n, 7) poses: where the arm places, believing the estimate."""
    q_rel = _qmul(_qconj(true[:, 3:]), desired[:, 3:])
    p_rel = _qrot(_qconj(true[:, 3:]), desired[:, :3] - true[:, :3])
    q = _qmul(est[:, 3:], q_rel)
    return np.concatenate([est[:, :3] + _qrot(est[:, 3:], p_rel), q / np.linalg.norm(q, axis=-1, keepdims=True)], axis=-1)


def _running(p: np.ndarray, y: np.ndarray, window: int = 100) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Running accuracy, running Brier, and |mean P̂ − success rate| over the last
    `window` usable predictions, per interaction (NaN before the first usable one)."""
    ok = ~np.isnan(p)
    pz = np.where(ok, p, 0.0)
    m = np.cumsum(ok)
    correct = np.cumsum(ok & ((pz >= 0.5) == y))
    sq = np.cumsum(np.where(ok, (pz - y) ** 2, 0.0))
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = np.where(m > 0, correct / np.maximum(m, 1), np.nan)
        brier = np.where(m > 0, sq / np.maximum(m, 1), np.nan)
    # trailing window over usable predictions only
    idx = np.flatnonzero(ok)
    gap = np.full(len(p), np.nan)
    if len(idx):
        cp = np.concatenate([[0.0], np.cumsum(p[idx])])
        cy = np.concatenate([[0.0], np.cumsum(y[idx].astype(float))])
        j = np.arange(1, len(idx) + 1)
        lo = np.maximum(0, j - window)
        g = np.abs((cp[j] - cp[lo]) - (cy[j] - cy[lo])) / (j - lo)
        last = m - 1  # index into usable list of the latest usable prediction at i
        has = m > 0
        gap[has] = g[last[has]]
    return acc, brier, gap


def part_shapes(part) -> dict[str, Any]:
    """Where to draw a part with `imrisk.producers.task.FlangePart`'s fields, in its body
    frame (m): the housing (cylinder), the flange (box), the ground under the centre of mass
    (the acceptance disc), and two label anchors above it."""
    hh, r = part.housing_height_m, part.housing_radius_m
    u0, u1, w, fh = part.flange_u0_m, part.flange_u1_m, part.flange_width_m, part.flange_height_m
    return {"housing_center": part.design_to_body(0.0, 0.0, hh / 2).tolist(), "housing_length": hh,
            "housing_radius": r, "flange_center": part.design_to_body((u0 + u1) / 2, 0.0, fh / 2).tolist(),
            "flange_half_sizes": [(u1 - u0) / 2, w / 2, fh / 2],
            "ground_below_com": part.design_to_body(part.com_design_m[0], 0.0, 0.0).tolist(),
            "label_low": part.design_to_body(0.0, 0.0, hh + 0.02).tolist(),
            "label_high": part.design_to_body(0.0, 0.0, hh + 0.09).tolist()}


def _verdict(success: bool | None, mode: str = "", fa_m: float = float("nan"), threshold_m: float = THRESHOLD_M) -> str:
    if success is None:
        return f"goal (f_a ≤ {threshold_m * 100:.0f} cm)"
    fa = "" if np.isnan(fa_m) else f" · f_a {fa_m * 100:.1f} cm"
    if success:
        return "SUCCESS" + fa
    return "FAILURE: " + (mode or "?").replace("_", " ") + fa


@dataclass
class RecordStats:
    """What `record_mission` wrote. `starts_s`: interaction → its start on ``sim_time`` (s);
    `failure_modes`: interaction → its outcome's failure mode ("none" on success), for
    interactions with an outcome; `predicted`: interactions whose prediction status is "ok"."""

    path: str
    interactions: int
    samples: int
    bytes: int
    seconds: float
    starts_s: dict[int, float] = field(default_factory=dict)
    failure_modes: dict[int, str] = field(default_factory=dict)
    predicted: set[int] = field(default_factory=set)


class RerunLogger:
    """Logs imrisk events into a rerun RecordingStream (see the module doc for entities).

    Usable live: construct with a stream (`open_recording("save:FILE"|"spawn"|"connect:ADDR")`,
    which sends the blueprint), call `log_scene()` once, then `log_detection`,
    `log_prediction`, `log_outcome`, `log_trajectory` as events arrive (any order within
    an interaction). Not thread-safe.
    """

    def __init__(self, rec, *, robot: bool = True, threshold_m: float = THRESHOLD_M,
                 shapes: Mapping[str, Any] | None = None):
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.robot = robot
        self.threshold_m = float(threshold_m)
        self.shapes = dict(PART_SHAPES_M if shapes is None else shapes)
        self._tree = None
        self._start_s: dict[int, float] = {}
        self._clock_s = 0.0
        self._est: dict[int, np.ndarray] = {}
        self._sigma: dict[int, np.ndarray] = {}
        self._probs: dict[int, dict[str, float]] = {}
        self._pred: dict[int, tuple[str, str]] = {}
        self._series: set[str] = set()
        self._desired: np.ndarray | None = None
        self._goal_declared = False
        self._p: list[float] = []
        self._y: list[bool] = []
        self._with_traj: set[int] = set()

    # ------------------------------------------------------------------ static scene
    def log_scene(self) -> None:
        """Static parts: the robot model and its base in the world, the true part and the
        ghost, frame axes, series styles. The goal's shapes follow with its first pose
        (`_declare_goal`), so that nothing is drawn at the world origin before."""
        rr, rec = self.rr, self.rec
        if self.robot:
            urdf = panda_urdf_path()
            # the URDF's meshes are package://meshes/...; the package root is its directory
            prev = os.environ.get("ROS_PACKAGE_PATH")
            os.environ["ROS_PACKAGE_PATH"] = str(urdf.parent) + (os.pathsep + prev if prev else "")
            try:
                rec.log_file_from_path(str(urdf), entity_path_prefix="world/robot", static=True)
                self._tree = rr.urdf.UrdfTree.from_file_path(str(urdf), entity_path_prefix="world/robot")
            finally:
                if prev is None:
                    os.environ.pop("ROS_PACKAGE_PATH", None)
                else:
                    os.environ["ROS_PACKAGE_PATH"] = prev
            base = np.asarray(T_WORLD_PANDA_BASE)
            rec.log("world/robot/base", rr.Transform3D(translation=base[:3], quaternion=base[3:],
                                                       parent_frame=WORLD_FRAME, child_frame="panda_link0"),
                    static=True)
        s = self.shapes
        self._part("world/object", "solid", None)
        self._part("world/estimate", "transparentfillmajorwireframe", 0.0012)
        rec.log("world/object/housing", rr.Cylinders3D.from_fields(colors=[TRUE_RGBA]), static=True)
        rec.log("world/object/flange", rr.Boxes3D.from_fields(colors=[TRUE_RGBA]), static=True)
        # labels stacked above the part (body z points down when upright), so that they do not
        # overlap when the truth and the estimate coincide
        rec.log("world/object/label", rr.Points3D([s["label_low"]], radii=[0.002], colors=[TRUE_RGBA],
                                                  labels=["true object"], show_labels=True), static=True)
        rec.log("world/estimate/label", rr.Points3D.from_fields(positions=[s["label_high"]], radii=[0.002],
                                                                labels=["estimate"], show_labels=True), static=True)
        rec.log("world/grasp", rr.TransformAxes3D(0.05), static=True)
        for key, (group, leaf, label) in _SIGMA_AXES.items():
            rec.log(f"metrics/{group}/{leaf}", rr.SeriesLines(names=[label], colors=[_AXIS_RGBA[leaf]], widths=[2.0]),
                    static=True)
        rec.log("metrics/p_success/outcome_success", rr.SeriesPoints(names=["success"], markers=["circle"],
                                                                     colors=[GOAL_RGBA[True]], marker_sizes=[4.0]),
                static=True)
        rec.log("metrics/p_success/outcome_failure", rr.SeriesPoints(names=["failure"], markers=["cross"],
                                                                     colors=[GOAL_RGBA[False]], marker_sizes=[7.0]),
                static=True)
        for leaf, label, rgba in (("accuracy", "accuracy", (120, 200, 255, 255)), ("brier", "Brier", (240, 200, 60, 255)),
                                  ("calibration_error_last100", "|calibration gap| (last 100)", (200, 120, 255, 255))):
            rec.log(f"metrics/running/{leaf}", rr.SeriesLines(names=[label], colors=[rgba]), static=True)

    def _part(self, entity: str, fill: str, line_radius_m: float | None) -> None:
        s, rr, lr = self.shapes, self.rr, None if line_radius_m is None else [line_radius_m]
        self.rec.log(f"{entity}/housing", rr.Cylinders3D.from_fields(
            lengths=[s["housing_length"]], radii=[s["housing_radius"]], centers=[s["housing_center"]], fill_mode=fill,
            line_radii=lr), static=True)
        self.rec.log(f"{entity}/flange", rr.Boxes3D.from_fields(
            half_sizes=[s["flange_half_sizes"]], centers=[s["flange_center"]], fill_mode=fill, radii=lr), static=True)

    def _declare_goal(self) -> None:
        """The goal's static shapes, once, when its first pose is logged."""
        if self._goal_declared:
            return
        self._goal_declared = True
        rr, rec, r = self.rr, self.rec, self.threshold_m
        self._part("world/target", "majorwireframe", 0.0015)
        # the acceptance region drawn as a disc of radius threshold around the goal position (f_a
        # also charges 10 cm per radian of rotation error, so the disc is the zero-rotation bound)
        rec.log("world/target/acceptance", rr.Ellipsoids3D.from_fields(
            half_sizes=[(r, r, 0.0015)], centers=[self.shapes["ground_below_com"]], fill_mode="solid"), static=True)
        rec.log("world/verdict", rr.Points3D.from_fields(radii=[0.004], show_labels=True), static=True)
        for e, size in (("world/target", 0.08), ("world/place", 0.05)):
            rec.log(e, rr.TransformAxes3D(size), static=True)

    def _declare_series(self, column: str) -> str:
        leaf, label = probability_series(column)
        if leaf not in self._series:
            self._series.add(leaf)
            self.rec.log(f"metrics/p_success/{leaf}", self.rr.SeriesLines(
                names=[f"P(success) {label}"], colors=[_P_RGBA.get(leaf, (200, 200, 200, 255))], widths=[2.0]),
                static=True)
        return leaf

    # ------------------------------------------------------------------ timelines
    def _start(self, interaction_id: int) -> float:
        if interaction_id not in self._start_s:
            self._start_s[interaction_id] = self._clock_s
        return self._start_s[interaction_id]

    def _idx(self, ids: Sequence[int], sim_s: Sequence[float]):
        rr = self.rr
        return [rr.TimeColumn("interaction", sequence=np.asarray(ids, dtype=np.int64)),
                rr.TimeColumn("sim_time", duration=np.asarray(sim_s, dtype=np.float64))]

    def _poses(self, entity: str, ids, sim_s, poses: np.ndarray) -> None:
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
        self.rec.send_columns(entity, indexes=self._idx(ids, sim_s),
                              columns=self.rr.Transform3D.columns(translation=poses[:, :3], quaternion=poses[:, 3:]))

    def _scalars(self, entity: str, ids, sim_s, values) -> None:
        self.rec.send_columns(entity, indexes=self._idx(ids, sim_s),
                              columns=self.rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64)))

    def _paint(self, ids, sim_s, success: Sequence[bool | None], verdicts: Sequence[str], goal_pos=None) -> None:
        """Ghost and goal colours by outcome, per interaction; the verdict as a label beside
        the goal position (`goal_pos`, (n, 3) world), when known."""
        rr, idx = self.rr, self._idx(ids, sim_s)
        ghost = np.array([GHOST_RGBA[s] for s in success], dtype=np.uint8)
        goal = np.array([GOAL_RGBA[s] for s in success], dtype=np.uint8)
        accept = np.array([ACCEPT_RGBA[s] for s in success], dtype=np.uint8)
        self.rec.send_columns("world/estimate/housing", indexes=idx, columns=rr.Cylinders3D.columns(colors=ghost))
        self.rec.send_columns("world/estimate/label", indexes=idx, columns=rr.Points3D.columns(colors=ghost))
        self.rec.send_columns("world/estimate/flange", indexes=idx, columns=rr.Boxes3D.columns(colors=ghost))
        self.rec.send_columns("world/target/housing", indexes=idx, columns=rr.Cylinders3D.columns(colors=goal))
        self.rec.send_columns("world/target/flange", indexes=idx, columns=rr.Boxes3D.columns(colors=goal))
        self.rec.send_columns("world/target/acceptance", indexes=idx, columns=rr.Ellipsoids3D.columns(colors=accept))
        if goal_pos is not None:
            above = np.asarray(goal_pos, dtype=np.float64).reshape(-1, 3) + np.asarray(VERDICT_OFFSET_M)
            self.rec.send_columns("world/verdict", indexes=idx, columns=rr.Points3D.columns(
                positions=above, colors=goal, labels=list(verdicts)))

    def send_documents(self, ids, sim_s, texts: Sequence[str]) -> None:
        self.rec.send_columns("interaction/current", indexes=self._idx(ids, sim_s),
                              columns=self.rr.TextDocument.columns(text=list(texts),
                                                                   media_type=["text/markdown"] * len(texts)))

    # ------------------------------------------------------------------ bulk (columns)
    def send_detections(self, ids, est_pose: np.ndarray, sigma: np.ndarray, starts=None) -> None:
        """Per interaction at its start: the estimate ghost (pending colour), the grasp frame and σ (n rows)."""
        starts = [self._start(int(i)) for i in ids] if starts is None else starts
        self._poses("world/estimate", ids, starts, est_pose)
        self._poses("world/grasp", ids, starts, est_pose)
        sigma = np.asarray(sigma, dtype=np.float64).reshape(-1, len(SIGMA_NAMES))
        for k, name in enumerate(SIGMA_NAMES):
            group, leaf, _ = _SIGMA_AXES[name]
            self._scalars(f"metrics/{group}/{leaf}", ids, starts, sigma[:, k] * 1e3)  # m → mm, rad → mrad

    def send_predictions(self, ids, probabilities: Mapping[str, np.ndarray], starts=None) -> None:
        """Per interaction at its start: one series per probability column (NaN = no probability)."""
        starts = np.asarray([self._start(int(i)) for i in ids] if starts is None else starts, dtype=np.float64)
        for column, values in probabilities.items():
            leaf = self._declare_series(column)
            p = np.asarray(values, dtype=np.float64)
            ok = ~np.isnan(p)
            if ok.any():
                self._scalars(f"metrics/p_success/{leaf}", np.asarray(ids)[ok], starts[ok], p[ok])

    def send_goals(self, ids, starts, est_pose, true_pose, desired_pose) -> None:
        """Per interaction at its start: the goal ξ_d and the planned place frame, painted pending."""
        ids = np.asarray(ids)
        self._declare_goal()
        self._poses("world/target", ids, starts, desired_pose)
        if est_pose is not None:
            self._poses("world/place", ids, starts, _planned_place(np.asarray(est_pose).reshape(-1, 7),
                                                                   np.asarray(true_pose).reshape(-1, 7),
                                                                   np.asarray(desired_pose).reshape(-1, 7)))
        self._paint(ids, starts, [None] * len(ids), [_verdict(None, threshold_m=self.threshold_m)] * len(ids),
                    np.asarray(desired_pose).reshape(-1, 7)[:, :3])

    def send_outcomes(self, ids, ends, success, modes, fa_m, p_success, texts, object_end_pose=None,
                      desired_pose=None) -> None:
        """Per interaction at its end time: outcome colours and verdict, outcome markers,
        running metrics, the log line. `object_end_pose` (n, 7) with NaN rows: the object's
        end pose for interactions with no recorded trajectory (others are moved by their samples)."""
        ids = np.asarray(ids)
        ends = np.asarray(ends, dtype=np.float64)
        success = np.asarray(success, dtype=bool)
        self._paint(ids, ends, success.tolist(), [_verdict(bool(s), str(m), float(f)) for s, m, f in
                                                  zip(success, modes, fa_m)],
                    None if desired_pose is None else np.asarray(desired_pose).reshape(-1, 7)[:, :3])
        if object_end_pose is not None:
            ob = np.asarray(object_end_pose, dtype=np.float64).reshape(-1, 7)
            ok = ~np.isnan(ob).any(axis=1)
            if ok.any():
                self._poses("world/object", ids[ok], ends[ok], ob[ok])
        if success.any():
            self._scalars("metrics/p_success/outcome_success", ids[success], ends[success], np.ones(success.sum()))
        if (~success).any():
            self._scalars("metrics/p_success/outcome_failure", ids[~success], ends[~success], np.zeros((~success).sum()))
        acc, brier, gap = _running(np.asarray(p_success, dtype=np.float64), success)
        for name, v in (("accuracy", acc), ("brier", brier), ("calibration_error_last100", gap)):
            ok = ~np.isnan(v)
            if ok.any():
                self._scalars(f"metrics/running/{name}", ids[ok], ends[ok], v[ok])
        self.rec.send_columns("log/interactions", indexes=self._idx(ids, ends),
                              columns=self.rr.TextLog.columns(text=list(texts), level=[
                                  "INFO" if s else "WARN" for s in success]))

    def send_samples(self, ids, sim_s, q_rad: np.ndarray, object_pose: np.ndarray) -> None:
        """Trajectory samples (rows): joints and the true object pose."""
        q = np.asarray(q_rad, dtype=np.float64).reshape(-1, 9)
        if self._tree is not None:
            import warnings

            names = _ARM_JOINTS + _FINGER_JOINTS
            for k, name in enumerate(names):
                joint = self._tree.get_joint_by_name(name)
                if joint is None:
                    continue
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", UserWarning)  # clamping at limits
                    cols = joint.compute_transform_columns(q[:, k].tolist(), clamp=True)
                self.rec.send_columns(f"world/robot/joints/{name}", indexes=self._idx(ids, sim_s), columns=cols)
        self._poses("world/object", ids, sim_s, object_pose)

    # ------------------------------------------------------------------ live (one event)
    def _document_now(self, i: int, t_s: float, outcome=None) -> None:
        rec, status = self._pred.get(i, ("?", "missing"))
        self.send_documents([i], [t_s], [_current_md(i, self._sigma.get(i), self._probs.get(i, {}), rec, status,
                                                 outcome, self.threshold_m)])

    def log_detection(self, det) -> None:
        i = int(det.interaction_id)
        est = det.estimated_pose.as_array()
        self._est[i] = est
        self._sigma[i] = np.asarray(det.sigma, dtype=np.float64)
        start = self._start(i)
        self.send_detections([i], est[None], self._sigma[i][None])
        goal = None
        if self._desired is not None:  # the goal of the previous interaction, until this one's outcome says
            self._poses("world/target", [i], [start], self._desired)
            goal = self._desired[None, :3]
        self._paint([i], [start], [None], [_verdict(None, threshold_m=self.threshold_m)], goal)
        self._document_now(i, start)

    def log_prediction(self, pred) -> None:
        i = int(pred.interaction_id)
        probs = {f.name: (np.nan if getattr(pred, f.name) is None else float(getattr(pred, f.name)))
                 for f in fields(pred) if f.name.startswith("p_success")}
        self._probs[i] = probs
        self._pred[i] = (pred.recommendation, pred.status)
        self.send_predictions([i], {k: np.array([v]) for k, v in probs.items()})
        self._document_now(i, self._start(i))

    def log_outcome(self, out) -> None:
        i = int(out.interaction_id)
        probs = self._probs.get(i, {})
        p = probs.get("p_success", np.nan)
        rec, status = self._pred.get(i, ("?", "missing"))
        self._p.append(p)
        self._y.append(bool(out.success))
        end = max(self._clock_s, self._start(i))
        # a real (schema v2) Outcome may carry no poses and no f_a distance: those parts are skipped
        fa_m = float("nan") if out.fa_distance_m is None else float(out.fa_distance_m)
        desired = None if out.desired_pose is None else out.desired_pose.as_array()
        est = self._est.get(i)
        if desired is not None and self._desired is None:  # the first goal: its shapes, and its pose back to this interaction's start
            self._declare_goal()
            start = self._start(i)
            self._poses("world/target", [i], [start], desired)
            self._paint([i], [start], [None], [_verdict(None, threshold_m=self.threshold_m)], desired[None, :3])
        if desired is not None:
            self._desired = desired
        text = _line(i, p, rec, status, bool(out.success), out.failure_mode, fa_m)
        # running metrics need the history: compute on the whole sequence, send the last row
        acc, brier, gap = _running(np.array(self._p), np.array(self._y))
        s = bool(out.success)
        if desired is not None:
            self._poses("world/target", [i], [end], desired)
            if est is not None and out.true_start_pose is not None:
                true = out.true_start_pose.as_array()
                self._poses("world/place", [i], [end], _planned_place(est[None], true[None], desired[None]))
            self._paint([i], [end], [s], [_verdict(s, out.failure_mode, fa_m)], desired[None, :3])
        self._scalars(f"metrics/p_success/outcome_{'success' if s else 'failure'}", [i], [end], [float(s)])
        for name, v in (("accuracy", acc), ("brier", brier), ("calibration_error_last100", gap)):
            if not np.isnan(v[-1]):
                self._scalars(f"metrics/running/{name}", [i], [end], [v[-1]])
        if i not in self._with_traj and out.end_pose is not None:
            self._poses("world/object", [i], [end], out.end_pose.as_array())
        self._document_now(i, end, (s, out.failure_mode, fa_m))
        self.rec.send_columns("log/interactions", indexes=self._idx([i], [end]), columns=self.rr.TextLog.columns(
            text=[text], level=["INFO" if out.success else "WARN"]))  # on both timelines, like the bulk replay
        self._clock_s = max(self._clock_s, end + _GAP_S)

    def log_trajectory(self, traj) -> None:
        i = int(traj.interaction_id)
        t = np.asarray(traj.t_s, dtype=np.float64)
        if not len(t):
            return
        start = self._start(i)
        self._with_traj.add(i)
        self.send_samples(np.full(len(t), i), start + t, np.asarray(traj.q_rad), np.asarray(traj.object_pose))
        self._clock_s = max(self._clock_s, start + float(t[-1]) + _GAP_S)

    def flush(self) -> None:
        self.rec.flush()


def _line(i: int, p: float, rec: str, status: str, success: bool, mode: str, fa_m: float) -> str:
    ps = "—" if np.isnan(p) else f"{p:.2f}"
    out = "success" if success else f"FAILURE ({mode})"
    fa = "" if fa_m is None or np.isnan(fa_m) else f", f_a={fa_m * 100:.1f} cm"  # a real operation has none
    return f"interaction {i}: P(success)={ps} [{status}] → {rec}; outcome {out}{fa}"


def _current_md(i: int, sigma: np.ndarray | None, probs: Mapping[str, float], rec: str, status: str,
                outcome: tuple[bool, str, float] | None, threshold_m: float = THRESHOLD_M) -> str:
    """The text panel of one interaction (markdown): σ, P(failure), recommendation, outcome."""
    if outcome is None:
        head, out, fa = "running …", "pending", "pending"
    else:
        s, mode, fa_m = outcome
        head = "SUCCESS" if s else f"FAILURE: {mode.replace('_', ' ')}"
        out = "success" if s else "failure"
        fa = f"{fa_m * 100:.1f} cm ({'≤' if fa_m <= threshold_m else '>'} {threshold_m * 100:.0f} cm)"
    if sigma is None:
        st = sr = "—"
    else:
        st = " · ".join(f"{a} {v * 1e3:.1f}" for a, v in zip("xyz", sigma[:3])) + " mm"
        sr = " · ".join(f"{a} {v * 1e3:.0f}" for a, v in zip(("roll", "pitch", "yaw"), sigma[3:])) + " mrad"
    pf = " · ".join(f"{probability_series(k)[1]} {'—' if np.isnan(v) else f'{1 - v:.2f}'}" for k, v in probs.items())
    mode = "" if outcome is None or outcome[0] else f" ({outcome[1]})"
    rows = [("σ translation", st), ("σ rotation", sr), ("P(failure)", pf or "—"), ("recommendation", f"{rec} ({status})"),
            ("outcome (failure mode)", out + mode), ("f_a distance", fa)]
    return (f"### Interaction {i}: {head}\n\n{_LEGEND_MD}\n\n| | |\n|---|---|\n"
            + "\n".join(f"| **{k}** | {v} |" for k, v in rows) + "\n")


_LEGEND_MD = ("orange: true object · ghost: estimate ξ̂₀ · wireframe + disc: goal ξ_d (f_a ≤ 5 cm) — "
              "blue/grey while running, **green** success, **red** failure")


# ----------------------------------------------------------------------------- bulk replay

def _probability_columns(con) -> list[str]:
    """The prediction's probability columns in the interactions view: ``p_success`` first,
    then any other ``p_success_*`` (calibrated, published, per expert …) in view order."""
    sql = "SELECT * FROM interactions LIMIT 0"
    names = [d[0] for d in retrying(lambda: con.execute(sql).description, sql)]
    cols = [n for n in names if n == "p_success" or n.startswith("p_success_")]
    return sorted(cols, key=lambda n: n != "p_success")


def record_mission(store: str | Path, mission: str, rrd_path: str | Path, *, interaction: int | None = None,
                   robot: bool = True, spawn: bool = False, con=None) -> RecordStats:
    """Replay `mission` of `store` into a .rrd file (send_columns per entity), with the
    imrisk blueprint (`rerun_blueprint.blueprint`) in the file, active and default.

    `interaction`: only that one. `spawn`: also stream to a viewer (needs a display;
    headless → ConfigError). StoreError for a missing store, unknown mission or
    interaction."""
    import rerun as rr

    from imrisk.consumers.analysis.report import open_store

    t0 = time.perf_counter()
    con = con or open_store(store)
    missions = [r[0] for r in retrying(lambda: con.execute("SELECT DISTINCT mission_id FROM detections").fetchall(),
                                       "SELECT DISTINCT mission_id FROM detections")]
    if not missions:
        raise StoreError("the store holds no interactions", reason="empty_store", field="store", value=str(store))
    if mission not in missions:
        raise StoreError("no such mission in the store", reason="unknown_mission", field="mission", value=mission)
    if spawn and not has_display():
        raise ConfigError("cannot open a viewer: no display here (headless); record to a file "
                          "(spawn=False) and open it with `rerun FILE` where a display exists", reason="no_display",
                          field="spawn", value=True)
    where = "mission_id = ?" + (" AND interaction_id = ?" if interaction is not None else "")
    params: list[Any] = [mission] + ([int(interaction)] if interaction is not None else [])
    sig = ", ".join(SIGMA_NAMES)
    pcols = _probability_columns(con)
    psel = "".join(f"coalesce({c}, 'NaN'::DOUBLE) AS {c}, " for c in pcols)
    sql_it = f"""
        SELECT interaction_id, {sig}, est_x_m, est_y_m, est_z_m, est_qx, est_qy, est_qz, est_qw,
               {psel}coalesce(recommendation, '?') AS rec,
               coalesce(prediction_status, 'missing') AS status, success, failure_mode, fa_distance_m,
               true_x_m, true_y_m, true_z_m, true_qx, true_qy, true_qz, true_qw,
               end_x_m, end_y_m, end_z_m, end_qx, end_qy, end_qz, end_qw
        FROM interactions WHERE {where} ORDER BY interaction_id"""
    it = retrying(lambda: con.execute(sql_it, params).fetchnumpy(), sql_it)
    ids = np.asarray(it["interaction_id"], dtype=np.int64)
    if interaction is not None and not len(ids):
        raise StoreError("no such interaction in the mission", reason="unknown_interaction", field="interaction",
                         value=interaction)
    sql_des = f"""SELECT interaction_id, desired_x_m, desired_y_m, desired_z_m, desired_qx, desired_qy,
        desired_qz, desired_qw FROM outcomes WHERE {where}
        QUALIFY row_number() OVER (PARTITION BY interaction_id ORDER BY t_ns, source, seq) = 1
        ORDER BY interaction_id"""
    des = retrying(lambda: con.execute(sql_des, params).fetchnumpy(), sql_des)
    sql_tr = f"""SELECT interaction_id, t_s, q_rad, object_pose FROM trajectories WHERE {where}
        ORDER BY interaction_id, t_ns, source, seq"""
    tr = retrying(lambda: con.sql(sql_tr, params=params).to_arrow_table(), sql_tr)

    # mission sim clock: each interaction starts after the previous trajectory (+ gap)
    dur = {}
    if tr.num_rows:
        tid = tr.column("interaction_id").to_numpy()
        last = [x[-1] if x else 0.0 for x in tr.column("t_s").to_pylist()]
        for i, t_end in zip(tid, last):
            dur[int(i)] = max(dur.get(int(i), 0.0), float(t_end))
    starts = np.empty(len(ids))
    clock = 0.0
    for k, i in enumerate(ids):
        starts[k] = clock
        clock += dur.get(int(i), 0.0) + _GAP_S
    ends = starts + np.array([dur.get(int(i), 0.0) for i in ids])
    start_of = dict(zip(ids.tolist(), starts.tolist()))

    rrd_path = Path(rrd_path)
    rrd_path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream("imrisk", recording_id=f"{mission}" + (f"-{interaction}" if interaction is not None else ""))
    if spawn:
        rec.spawn()
        rec.set_sinks(rr.FileSink(str(rrd_path)), rr.GrpcSink())
    else:
        rec.save(str(rrd_path))
    rec.send_blueprint(blueprint(), make_active=True, make_default=True)
    lg = RerunLogger(rec, robot=robot)
    lg.log_scene()
    plabels = ", ".join(probability_series(c)[1] for c in pcols) or "none"
    rec.log("mission", rr.TextDocument(f"mission {mission}: {len(ids)} interaction(s) from {store}; "
                                       f"probability columns: {plabels}"), static=True)
    if len(ids):
        sigma = np.column_stack([np.asarray(it[c], dtype=np.float64) for c in SIGMA_NAMES])
        est = np.column_stack([np.asarray(it[c], dtype=np.float64) for c in
                               ("est_x_m", "est_y_m", "est_z_m", "est_qx", "est_qy", "est_qz", "est_qw")])
        probs = {c: np.asarray(it[c], dtype=np.float64) for c in pcols}
        p = probs.get("p_success", np.full(len(ids), np.nan))
        lg.send_detections(ids, est, sigma, starts)
        lg.send_predictions(ids, probs, starts)
        recs, stats = it["rec"], it["status"]
        has_out = ~np.ma.getmaskarray(np.ma.asarray(it["success"]))
        succ_all = np.ma.asarray(it["success"]).filled(False).astype(bool)
        modes_all = np.ma.asarray(it["failure_mode"]).filled("")
        fa_all = np.ma.asarray(it["fa_distance_m"]).filled(np.nan).astype(np.float64)

        def doc(k: int, done: bool) -> str:
            outcome = (bool(succ_all[k]), str(modes_all[k]), float(fa_all[k])) if done else None
            return _current_md(int(ids[k]), sigma[k], {c: float(v[k]) for c, v in probs.items()}, str(recs[k]),
                               str(stats[k]), outcome, lg.threshold_m)

        lg.send_documents(ids, starts, [doc(k, False) for k in range(len(ids))])
        if has_out.any():
            o_ids = ids[has_out]
            true = np.column_stack([np.ma.asarray(it[c]).filled(np.nan).astype(np.float64) for c in
                                    ("true_x_m", "true_y_m", "true_z_m", "true_qx", "true_qy", "true_qz", "true_qw")])[has_out]
            dmap = {int(i): row for i, row in zip(des["interaction_id"], np.column_stack(
                [np.asarray(des[c], dtype=np.float64) for c in ("desired_x_m", "desired_y_m", "desired_z_m",
                                                                "desired_qx", "desired_qy", "desired_qz", "desired_qw")]))}
            desired = np.array([dmap[int(i)] for i in o_ids])
            succ, modes, fa = succ_all[has_out], modes_all[has_out], fa_all[has_out]
            texts = [_line(int(i), float(pp), str(r), str(s), bool(y), str(m), float(f)) for i, pp, r, s, y, m, f in
                     zip(o_ids, p[has_out], recs[has_out], stats[has_out], succ, modes, fa)]
            endp = np.column_stack([np.ma.asarray(it[c]).filled(np.nan).astype(np.float64) for c in
                                    ("end_x_m", "end_y_m", "end_z_m", "end_qx", "end_qy", "end_qz", "end_qw")])[has_out]
            no_traj = np.array([int(i) not in dur for i in o_ids])
            if no_traj.any():  # no samples: the true object stands at its start pose until the end
                lg._poses("world/object", o_ids[no_traj], starts[has_out][no_traj], true[no_traj])
            endp[~no_traj] = np.nan
            lg.send_goals(o_ids, starts[has_out], est[has_out], true, desired)
            lg.send_outcomes(o_ids, ends[has_out], succ, modes, fa, p[has_out], texts, object_end_pose=endp,
                             desired_pose=desired)
            lg.send_documents(o_ids, ends[has_out], [doc(k, True) for k in np.flatnonzero(has_out)])
    n_samples = 0
    if tr.num_rows:
        import pyarrow.compute as pc

        lens = pc.list_value_length(tr.column("t_s")).to_numpy(zero_copy_only=False)
        rid = np.repeat(tr.column("interaction_id").to_numpy().astype(np.int64), lens)
        t = pc.list_flatten(tr.column("t_s")).to_numpy()
        q = pc.list_flatten(pc.list_flatten(tr.column("q_rad"))).to_numpy().reshape(-1, 9)
        ob = pc.list_flatten(pc.list_flatten(tr.column("object_pose"))).to_numpy().reshape(-1, 7)
        sim = t + _lookup(start_of, rid)
        n_samples = len(t)
        if n_samples:
            lg.send_samples(rid, sim, q, ob)
    rec.flush()
    rec.disconnect()
    size = rrd_path.stat().st_size if rrd_path.exists() else 0
    modes = {}
    if len(ids):
        modes = {int(i): ("none" if y else str(m)) for i, y, m, o in zip(ids, succ_all, modes_all, has_out) if o}
    predicted = {int(i) for i, s in zip(ids, it["status"]) if s == "ok"} if len(ids) else set()
    return RecordStats(str(rrd_path), int(len(ids)), int(n_samples), int(size), time.perf_counter() - t0,
                       {int(i): float(t) for i, t in zip(ids, starts)}, modes, predicted)


def _lookup(mapping: dict[int, float], keys: np.ndarray) -> np.ndarray:
    """Vectorised dict lookup for many sample rows (interaction id → start time)."""
    ks = np.fromiter(mapping.keys(), dtype=np.int64, count=len(mapping))
    vs = np.fromiter(mapping.values(), dtype=np.float64, count=len(mapping))
    order = np.argsort(ks)
    pos = np.searchsorted(ks[order], keys)
    return vs[order][np.clip(pos, 0, len(ks) - 1)]
