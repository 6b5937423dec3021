"""Labelling parameters and the task presets (docs/labelling.md, "Presets")."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

from . import _core
from .errors import ConfigError

#: Recording interval of robomimic demonstrations (20 Hz), seconds.
DEMO_DT = 0.05
#: The default of every parameter: the C++ core's configuration structs' (read from the
#: binding, so the two sides cannot drift).
_DEFAULTS = _core.label_config_defaults()
#: Values of ``LabelConfig.matching``: the authors' ordinal matching and the time-aware alignment.
MATCHING_MODES = _core.label_config_choices()["matching"]
#: Values of ``LabelConfig.rules``: the project's labelling rules, or the authors' labeller
#: reproduced exactly (docs/labelling.md, "Reference mode").
RULES = _core.label_config_choices()["rules"]
#: Whole-number parameters are C++ ints.
_INT_LIMIT = 2**31
#: The interval the authors' labeller divides position differences by, seconds. The published
#: thresholds were tuned on velocities 1.25 times the true ones, so the presets keep it.
AUTHORS_VELOCITY_INTERVAL = 0.04


@dataclass
class LabelConfig:
    """Every parameter of the labelling core; units are frames, metres and seconds.

    Field meanings are those of docs/labelling.md. Build one with :func:`preset` and override
    fields with :meth:`replace`.
    """

    # "authors" reproduces the authors' labeller exactly; matching, the align_* fields,
    # snap_to_command, detach_at_onset, onset_speed and onset_window then do not apply.
    rules: str = _DEFAULTS["rules"]
    # Motion segmentation.
    window: int = _DEFAULTS["window"]
    polyorder: int = _DEFAULTS["polyorder"]
    theta: tuple[float, float, float] = _DEFAULTS["theta"]
    velocity_interval: float = _DEFAULTS["velocity_interval"]
    min_segment: int = _DEFAULTS["min_segment"]
    min_boundary_gap: int = _DEFAULTS["min_boundary_gap"]
    stable_fraction: float = _DEFAULTS["stable_fraction"]
    subtle_half_window: int = _DEFAULTS["subtle_half_window"]
    subtle_range_fraction: float = _DEFAULTS["subtle_range_fraction"]
    # The onset speed (the path smoothed with a short window, over the true frame interval).
    onset_window: int = _DEFAULTS["onset_window"]
    frame_interval: float = _DEFAULTS["frame_interval"]
    # Gripper timeline.
    change_threshold: float = _DEFAULTS["change_threshold"]
    fill_gap: int = _DEFAULTS["fill_gap"]
    min_closing: int = _DEFAULTS["min_closing"]
    # An interval that changes the finger width by less than this (m) is jitter.
    min_travel: float = _DEFAULTS["min_travel"]
    correction_window: int = _DEFAULTS["correction_window"]
    correction_min_moving: int = _DEFAULTS["correction_min_moving"]
    moving_speed: float = _DEFAULTS["moving_speed"]
    closed_width: float = _DEFAULTS["closed_width"]
    # Real-robot gripper options (off for robomimic data).
    merge_hiccups: bool = _DEFAULTS["merge_hiccups"]
    hiccup_max_open: int = _DEFAULTS["hiccup_max_open"]
    merge_idle_gaps: bool = _DEFAULTS["merge_idle_gaps"]
    idle_gap_max: int = _DEFAULTS["idle_gap_max"]
    idle_reversal_max: float = _DEFAULTS["idle_reversal_max"]
    keep_large_short: bool = _DEFAULTS["keep_large_short"]
    large_short_min_travel: float = _DEFAULTS["large_short_min_travel"]
    mask_setpoint_frames: bool = _DEFAULTS["mask_setpoint_frames"]
    # Start grasps and releases on the frame the binary gripper command switched, instead of
    # the first frame the fingers move (one or more frames later) as the authors do.
    snap_to_command: bool = _DEFAULTS["snap_to_command"]
    # Detach where the arm starts moving after the closing (onset speed above onset_speed,
    # m/s), instead of the authors' rule on the widely smoothed motion phases.
    detach_at_onset: bool = _DEFAULTS["detach_at_onset"]
    onset_speed: float = _DEFAULTS["onset_speed"]
    # Without the object at its goal: interact at the start of the slow-motion run just before
    # the moving phase holding the release (a person's slow alignment; off: scripted experts
    # approach slowly too, docs/labelling.md section 3).
    interact_at_slow_alignment: bool = _DEFAULTS["interact_at_slow_alignment"]
    # With the object's position (obs/object): detach where the object's lowest point rises
    # (more than object_lift above its height at the grasp, and object_rise more within the
    # next object_rise_frames frames) and land where it is back within object_rest_tolerance
    # of its final height (docs/labelling.md, section 3).
    object_events: bool = _DEFAULTS["object_events"]
    object_lift: float = _DEFAULTS["object_lift"]
    object_rise_frames: int = _DEFAULTS["object_rise_frames"]
    object_rise: float = _DEFAULTS["object_rise"]
    object_rest_tolerance: float = _DEFAULTS["object_rest_tolerance"]
    # With the object's position and goal_height > 0: interact at the first frame the held
    # object is within goal_radius of its final place horizontally and less than goal_height
    # above it (the task's goal geometry; the square preset sets the peg's 0.13 m).
    goal_height: float = _DEFAULTS["goal_height"]
    goal_radius: float = _DEFAULTS["goal_radius"]
    # The object as a box of these half-extents along its own axes (m): a tilted object's
    # lowest point, z - sum_i half_i |R[2, i]|, not its centre, leaves the table and meets the
    # goal (the presets: the can's and the square nut's, from robosuite's models). All 0: the
    # centre.
    object_half_x: float = _DEFAULTS["object_half_x"]
    object_half_y: float = _DEFAULTS["object_half_y"]
    object_half_z: float = _DEFAULTS["object_half_z"]
    # How grasps and releases find their gripper intervals (docs/labelling.md, sections 3, 3a):
    # "ordinal" is the authors' k-th grasp to k-th closing; "aligned" the time-aware alignment.
    matching: str = _DEFAULTS["matching"]
    align_time_constant: float = _DEFAULTS["align_time_constant"]
    align_anchor_weight: float = _DEFAULTS["align_anchor_weight"]
    align_state_cost: float = _DEFAULTS["align_state_cost"]
    align_miss_cost: float = _DEFAULTS["align_miss_cost"]
    align_skip_cost: float = _DEFAULTS["align_skip_cost"]
    align_empty_width: float = _DEFAULTS["align_empty_width"]
    align_empty_cost: float = _DEFAULTS["align_empty_cost"]
    align_max_stretch: float = _DEFAULTS["align_max_stretch"]
    # Which preset the values came from ("custom" when built by hand).
    preset: str = field(default="custom", compare=False)

    def __post_init__(self) -> None:
        self._check_types()
        self.theta = tuple(float(t) for t in self.theta)
        self.validate()

    def _check_types(self) -> None:
        """Every field has its declared kind: whole numbers for frame counts (a bool is not
        one), finite real numbers for the rest, true/false for switches, 3 numbers for theta."""
        for f in dataclasses.fields(self):
            value, kind = getattr(self, f.name), f.type
            if kind == "int":
                ok = isinstance(value, int) and not isinstance(value, bool)
                if ok and not -_INT_LIMIT < value < _INT_LIMIT:
                    raise ConfigError(f"label config: {f.name} must be below 2**31 in size, got {value}")
                expected = "a whole number"
            elif kind == "float":
                ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
                expected = "a finite number"
            elif kind == "bool":
                ok, expected = isinstance(value, bool), "true or false"
            elif kind == "str":  # the choices (matching, rules) are checked by validate
                continue
            else:  # theta
                ok = (
                    isinstance(value, (list, tuple))
                    and len(value) == 3
                    and all(isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) for t in value)
                )
                expected = "3 finite numbers, e.g. [0.035, 0.015, 0.03]"
            if not ok:
                raise ConfigError(f"label config: {f.name} must be {expected}, got {value!r}")

    def validate(self) -> None:
        """The range checks live in the core (``keypose::label_config_problem``), so that C++
        callers check the same; the names of the enum values are checked here first."""
        if self.rules not in RULES:
            raise ConfigError(f"label config: rules must be one of {', '.join(RULES)}, got {self.rules!r}")
        if self.matching not in MATCHING_MODES:
            raise ConfigError(
                f"label config: matching must be one of {', '.join(MATCHING_MODES)}, got {self.matching!r}"
            )
        problem = _core.label_config_problem(self.to_dict())
        if problem:
            raise ConfigError(f"label config: {problem}")

    def replace(self, **overrides) -> "LabelConfig":
        """A copy with some fields changed; an unknown name is an error."""
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ConfigError(
                f"label config: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}"
            )
        return dataclasses.replace(self, **overrides)

    def at_frame_rate(self, fps: float) -> "LabelConfig":
        """The configuration for data recorded at ``fps`` frames per second: the frame
        interval becomes 1/fps and the velocity interval keeps its ratio to it (the presets'
        0.04 s at 20 Hz becomes 0.8/fps s). Parameters counted in frames stay as they are."""
        if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
            raise ConfigError(f"label config: the frame rate must be a positive number, got {fps!r}")
        interval = 1.0 / fps
        return self.replace(
            frame_interval=interval, velocity_interval=self.velocity_interval * interval / self.frame_interval
        )

    def to_dict(self) -> dict:
        # Every field is a number, a string or the theta tuple: no deep copy needed.
        values = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        values["theta"] = list(self.theta)
        return values

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, values: dict) -> "LabelConfig":
        return cls().replace(**values)


# Table I of the paper: Savitzky-Golay window and per-axis thresholds.
_TASK_PARAMETERS = {
    "can": (61, (0.030, 0.070, 0.040)),
    "square": (41, (0.035, 0.015, 0.030)),
    "tool_hang": (81, (0.022, 0.046, 0.049)),
}
#: The goal geometry of a task for the object-aware interact rule, from robosuite's models:
#: NutAssembly's square peg has its top at 0.95 m (body at 0.85 m, half-height 0.1 m) and the
#: nut rests on the 0.82 m table with its centre 0.01 m up (half-thickness 0.01 m), so the nut's
#: underside meets the peg top when its centre is 0.95 + 0.01 - 0.83 = 0.13 m above its rest.
_GOAL_HEIGHTS = {"square": 0.13}
#: The held object as a box about its centre (half-extents along its axes, m), from robosuite's
#: models: the square nut's ring reaches 0.03325 + 0.0105 m from its centre and is 0.01 m
#: half-thick (square-nut.xml; the handle, which the gripper holds up, is left out); the
#: can's convex hull has its bottom rim 0.0234 m from the axis, 0.0407 m below the centre
#: (can.xml's mesh as MuJoCo compiles it).
_OBJECT_HALF_EXTENTS = {"square": (0.04375, 0.04375, 0.01), "can": (0.0234, 0.0234, 0.0407)}

#: Overrides that turn on every real-robot gripper option (LeRobot-style data), e.g.
#: ``preset("square", **REAL_ROBOT_GRIPPER)``.
REAL_ROBOT_GRIPPER = {
    "merge_hiccups": True,
    "merge_idle_gaps": True,
    "keep_large_short": True,
    "mask_setpoint_frames": True,
}

#: Overrides that reproduce the authors' labeller (CQU-finnalweapon/Keyframe_detection) exactly,
#: demo for demo, e.g. ``preset("can", **AUTHORS_REFERENCE)``.
AUTHORS_REFERENCE = {"rules": "authors"}

#: Names accepted by :func:`preset`.
PRESETS = tuple(_TASK_PARAMETERS) + ("custom",)


def preset(name: str, **overrides) -> LabelConfig:
    """The configuration of a task preset, with optional overrides.

    ``can``, ``square`` and ``tool_hang`` reproduce the authors' labeller, including its 0.04 s
    velocity interval; ``custom`` uses the same defaults with the true 0.05 s interval.
    """
    key = name.lower().replace("-", "_")
    if key == "custom":
        return LabelConfig(preset="custom").replace(**overrides)
    if key not in _TASK_PARAMETERS:
        raise ConfigError(f"unknown task preset {name!r}; choose one of {', '.join(PRESETS)}")
    window, theta = _TASK_PARAMETERS[key]
    half_x, half_y, half_z = _OBJECT_HALF_EXTENTS.get(key, (0.0, 0.0, 0.0))
    config = LabelConfig(
        window=window,
        theta=theta,
        velocity_interval=AUTHORS_VELOCITY_INTERVAL,
        goal_height=_GOAL_HEIGHTS.get(key, 0.0),
        object_half_x=half_x,
        object_half_y=half_y,
        object_half_z=half_z,
        preset=key,
    )
    return config.replace(**overrides)
