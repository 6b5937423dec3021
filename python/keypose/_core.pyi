"""
keypose C++ core (private: use the keypose package)
"""

from __future__ import annotations

import collections.abc
import typing

import numpy
import numpy.typing

__all__: list[str] = [
    "DiffusionPolicy",
    "FILTER_DEFAULTS",
    "IK_DEFAULTS",
    "KEYPOSE_DIM",
    "KeyposePredictor",
    "LabelledDemo",
    "NoiseSchedule",
    "PRIMITIVES",
    "ReachError",
    "ReachMapCore",
    "ReachRobot",
    "WeightFileError",
    "combine_phases",
    "filter_candidates",
    "fit_normaliser",
    "label_axes",
    "label_config_choices",
    "label_config_defaults",
    "label_config_problem",
    "label_demos",
    "merge_boundaries",
    "minmax_scale",
    "moving_average_same",
    "nn_fma_peak_gflops",
    "nn_linear_gflops",
    "nn_read_weight_file",
    "nn_simd_level",
    "quats_to_r6d",
    "r6d_to_quats",
    "reach_build",
    "reach_orientation_bins",
    "reach_orientation_grid",
    "savgol_filter",
    "segment_signatures",
    "with_reach",
]

class LabelledDemo:
    """
    Labels of one demo held by the core; arrays are copied on request.
    """
    def array(self, name: str) -> typing.Any: ...
    def array_names(self) -> list[str]: ...
    @property
    def events(self) -> list:
        """
        (primitive code, subtask, frame, source frame, matched) per event
        """
    @property
    def labelled(self) -> bool: ...
    @property
    def notes(self) -> list[str]:
        """
        what the alignment skipped (extra gripper intervals); not flags
        """
    @property
    def problems(self) -> list[str]: ...

class ReachError(ValueError):
    pass

class ReachRobot:
    def __init__(self, path: str, site: str = "", joints: collections.abc.Sequence[str] = []) -> None: ...
    def fk(
        self, q: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], reference: bool = False
    ) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.float64]]: ...
    def ground_truth(
        self,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        restarts: typing.SupportsInt | typing.SupportsIndex = 64,
        seed: typing.SupportsInt | typing.SupportsIndex = 0,
        max_iterations: typing.SupportsInt | typing.SupportsIndex = 100,
        position_tolerance: typing.SupportsFloat | typing.SupportsIndex = 0.001,
        orientation_tolerance: typing.SupportsFloat | typing.SupportsIndex = 0.01,
        progress: typing.Any = None,
    ) -> numpy.typing.NDArray[numpy.uint8]: ...
    def ik(
        self,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        seeds: typing.Any = None,
        restarts: typing.SupportsInt | typing.SupportsIndex = 8,
        seed: typing.SupportsInt | typing.SupportsIndex = 0,
        max_iterations: typing.SupportsInt | typing.SupportsIndex = 100,
        position_tolerance: typing.SupportsFloat | typing.SupportsIndex = 0.001,
        orientation_tolerance: typing.SupportsFloat | typing.SupportsIndex = 0.01,
        check_collision: bool = True,
    ) -> tuple[numpy.typing.NDArray[numpy.uint8], numpy.typing.NDArray[numpy.float64]]: ...
    def in_collision(
        self,
        q: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        reference: bool = False,
        depth: typing.SupportsFloat | typing.SupportsIndex = 0.0,
    ) -> numpy.typing.NDArray[numpy.uint8]: ...
    def screen(
        self,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        position_tolerance: typing.SupportsFloat | typing.SupportsIndex,
        orientation_tolerance: typing.SupportsFloat | typing.SupportsIndex,
    ) -> tuple[numpy.typing.NDArray[numpy.uint8], numpy.typing.NDArray[numpy.uint8]]: ...
    @property
    def anchor_range(self) -> tuple[float, float]: ...
    @property
    def dof(self) -> int: ...
    @property
    def info(self) -> dict: ...
    @property
    def lower(self) -> list[float]: ...
    @property
    def upper(self) -> list[float]: ...

class ReachMapCore:
    @staticmethod
    def build_defaults() -> dict: ...
    @staticmethod
    def exact_defaults() -> dict: ...
    @staticmethod
    def load(path: str) -> ReachMapCore: ...
    def cell_centres(
        self, cells: typing.Annotated[numpy.typing.ArrayLike, numpy.int64]
    ) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.float64]]: ...
    def cell_of(
        self,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    ) -> numpy.typing.NDArray[numpy.int64]: ...
    def query(
        self,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        reachable: numpy.typing.NDArray[numpy.uint8],
        score: numpy.typing.NDArray[numpy.float32],
        min_value: typing.SupportsInt | typing.SupportsIndex = 1,
        rule: str = "any",
        interpolate: bool = False,
        threshold: typing.SupportsFloat | typing.SupportsIndex = 0.5,
    ) -> None: ...
    def query_exact(
        self,
        robot: ReachRobot,
        pos: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        reachable: numpy.typing.NDArray[numpy.uint8],
        score: numpy.typing.NDArray[numpy.float32],
        seeds: typing.SupportsInt | typing.SupportsIndex,
        max_iterations: typing.SupportsInt | typing.SupportsIndex,
        stall_ratio: typing.SupportsFloat | typing.SupportsIndex,
        colliding_seeds: typing.SupportsInt | typing.SupportsIndex,
        blocked_check: bool,
        reach_check: bool,
        threads: typing.SupportsInt | typing.SupportsIndex,
    ) -> None: ...
    def save(self, path: str) -> None: ...
    @property
    def cells(self) -> numpy.typing.NDArray[numpy.uint8]: ...
    @property
    def header(self) -> dict: ...

class WeightFileError(ValueError):
    pass

class KeyposePredictor:
    """
    The consistency-model keypose predictor in C++.
    """
    def __init__(self, path: str) -> None: ...
    def denoise(
        self,
        obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        x: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        sigma: typing.SupportsFloat | typing.SupportsIndex,
        reference: bool = False,
    ) -> numpy.typing.NDArray[numpy.float32]: ...
    def flops(
        self,
        batch: typing.SupportsInt | typing.SupportsIndex = 1,
        candidates: typing.SupportsInt | typing.SupportsIndex = 24,
    ) -> float:
        """
        Floating-point operations of one sampling call (multiply-adds count two).
        """
    def sample(
        self,
        obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        candidates: typing.SupportsInt | typing.SupportsIndex = 24,
        seed: typing.SupportsInt | typing.SupportsIndex = 0,
        reference: bool = False,
    ) -> dict: ...
    def sample_with_noise(
        self,
        obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        z: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        eps: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        reference: bool = False,
    ) -> dict: ...
    def stage_logits(
        self, obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], reference: bool = False
    ) -> numpy.typing.NDArray[numpy.float32]: ...
    @property
    def confidence_sigma(self) -> float: ...
    @property
    def header(self) -> str: ...
    @property
    def keypose_dim(self) -> int: ...
    @property
    def num_stages(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def parameters(self) -> int: ...
    @property
    def source(self) -> str: ...
    @property
    def threads(self) -> int: ...
    @threads.setter
    def threads(self, arg1: typing.SupportsInt | typing.SupportsIndex) -> None: ...

class NoiseSchedule:
    """
    The DDPM noise schedule with the DDPM and DDIM reverse steps.
    """
    def __init__(
        self,
        num_train_timesteps: typing.SupportsInt | typing.SupportsIndex = 100,
        beta_start: typing.SupportsFloat | typing.SupportsIndex = 0.0001,
        beta_end: typing.SupportsFloat | typing.SupportsIndex = 0.02,
        beta_schedule: str = "squaredcos_cap_v2",
        clip_sample: bool = True,
        clip_sample_range: typing.SupportsFloat | typing.SupportsIndex = 1.0,
    ) -> None: ...
    def step(
        self,
        sampler: str,
        eps: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        t: typing.SupportsInt | typing.SupportsIndex,
        prev_t: typing.SupportsInt | typing.SupportsIndex,
        sample: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        noise: typing.Any = None,
    ) -> numpy.typing.NDArray[numpy.float32]:
        """
        One reverse step (diffusers' DDPMScheduler / DDIMScheduler.step with epsilon prediction).
        """
    def timesteps(self, steps: typing.SupportsInt | typing.SupportsIndex) -> list[int]: ...
    @property
    def alphas_cumprod(self) -> numpy.typing.NDArray[numpy.float32]: ...

class DiffusionPolicy:
    """
    A DP or KP diffusion policy in C++.
    """
    def __init__(self, path: str) -> None: ...
    def flops_per_step(self) -> float: ...
    def predict_noise(
        self,
        x: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        timestep: typing.SupportsInt | typing.SupportsIndex,
        cond: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        reference: bool = False,
    ) -> numpy.typing.NDArray[numpy.float32]:
        """
        The denoiser alone on normalised inputs: eps (B, H, Da).
        """
    def sample(
        self,
        obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        keypose: typing.Any = None,
        sampler: str = "ddim",
        steps: typing.SupportsInt | typing.SupportsIndex = 10,
        seed: typing.SupportsInt | typing.SupportsIndex = 0,
        reference: bool = False,
    ) -> dict: ...
    def sample_with_noise(
        self,
        obs: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
        keypose: typing.Any,
        sampler: str,
        steps: typing.SupportsInt | typing.SupportsIndex,
        noise: typing.Annotated[numpy.typing.ArrayLike, numpy.float32],
        step_noise: typing.Any = None,
        reference: bool = False,
    ) -> dict: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def header(self) -> str: ...
    @property
    def horizon(self) -> int: ...
    @property
    def keypose_dim(self) -> int: ...
    @property
    def kind(self) -> str: ...
    @property
    def n_action_steps(self) -> int: ...
    @property
    def n_obs_steps(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def parameters(self) -> int: ...
    @property
    def schedule(self) -> NoiseSchedule: ...
    @property
    def source(self) -> str: ...
    @property
    def threads(self) -> int: ...
    @threads.setter
    def threads(self, arg1: typing.SupportsInt | typing.SupportsIndex) -> None: ...

def combine_phases(
    bounds: typing.Annotated[numpy.typing.ArrayLike, numpy.int64],
    signatures: typing.Annotated[numpy.typing.ArrayLike, numpy.int8],
) -> tuple:
    """
    Step 1.8: (bounds, signatures) of the phases.
    """

def filter_candidates(
    positions: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    r6d: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    confidence: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    reachable: typing.Annotated[numpy.typing.ArrayLike, numpy.uint8],
    max_modes: typing.SupportsInt | typing.SupportsIndex = 3,
    angle_threshold: typing.SupportsFloat | typing.SupportsIndex = 0.3490658503988659,
    distance_threshold: typing.SupportsFloat | typing.SupportsIndex = 0.05,
    threads: typing.SupportsInt | typing.SupportsIndex = 0,
) -> dict:
    """
    The propose-filter-generate filter over B states of N candidates (keypose/select.hpp).
    """

def fit_normaliser(
    keyposes: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    min_range: typing.SupportsFloat | typing.SupportsIndex = 1e-06,
) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.float64]]:
    """
    Per-dimension (low, high), each (1, 11), over stacked keyposes.
    """

def label_axes(
    averaged: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    theta: typing.Annotated[collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex], "FixedSize(3)"],
) -> numpy.typing.NDArray[numpy.int8]:
    """
    Step 1.4: per-axis labels in {-1, 0, 1}.
    """

def label_config_choices() -> dict:
    """
    The names of the values of the enum parameters (rules, matching), in the core's order.
    """

def label_config_defaults() -> dict:
    """
    Defaults of every labelling parameter, by keypose.LabelConfig's field names (the C++ structs').
    """

def label_config_problem(config: dict) -> str:
    """
    The first range problem of a labelling configuration (keypose.LabelConfig.to_dict()), or ''.
    """

def label_demos(
    demos: list,
    workflow: collections.abc.Sequence[
        tuple[
            typing.SupportsInt | typing.SupportsIndex,
            typing.SupportsInt | typing.SupportsIndex,
            typing.SupportsInt | typing.SupportsIndex,
            bool,
        ]
    ]
    | None,
    reference_length: typing.SupportsInt | typing.SupportsIndex,
    config: dict,
    threads: typing.SupportsInt | typing.SupportsIndex = 0,
) -> list[LabelledDemo]:
    """
    Labels every demo (a list of dicts of arrays), in parallel over demos; returns one LabelledDemo per demo. workflow: a list of (primitive code, subtask, frame, authors keypose) or None for auto mode.
    """

def merge_boundaries(
    labels: typing.Annotated[numpy.typing.ArrayLike, numpy.int8],
    min_segment: typing.SupportsInt | typing.SupportsIndex,
    min_gap: typing.SupportsInt | typing.SupportsIndex,
) -> numpy.typing.NDArray[numpy.int64]:
    """
    Steps 1.5-1.6: merged boundaries 0 ... T of (T, 3) axis labels.
    """

def minmax_scale(
    low: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex],
    high: collections.abc.Sequence[typing.SupportsFloat | typing.SupportsIndex],
    min_range: typing.SupportsFloat | typing.SupportsIndex = 1e-06,
) -> tuple[numpy.typing.NDArray[numpy.float64], numpy.typing.NDArray[numpy.float64]]:
    """
    (centre, half range) per channel of a min-max normaliser to [-1, 1]; a channel whose range is below min_range keeps half range 1.
    """

def moving_average_same(
    v: typing.Annotated[numpy.typing.ArrayLike, numpy.float64], width: typing.SupportsInt | typing.SupportsIndex
) -> numpy.typing.NDArray[numpy.float64]:
    """
    Step 1.3: numpy.convolve(mode='same') moving average per axis.
    """

def nn_fma_peak_gflops(seconds: typing.SupportsFloat | typing.SupportsIndex = 0.5) -> float:
    """
    Arithmetic peak of one core (register-resident FMA loop), GFLOP/s.
    """

def nn_linear_gflops(
    M: typing.SupportsInt | typing.SupportsIndex,
    K: typing.SupportsInt | typing.SupportsIndex,
    N: typing.SupportsInt | typing.SupportsIndex,
    seconds: typing.SupportsFloat | typing.SupportsIndex = 0.5,
) -> float:
    """
    Throughput of the engine's linear kernel on an (M, K) x (K, N) product, GFLOP/s.
    """

def nn_read_weight_file(path: str) -> tuple[str, dict]:
    """
    Reads and checks a weight file: (header JSON text, {name: float32 array}).
    """

def nn_simd_level() -> str:
    """
    Instruction set of the engine's fast kernels on this CPU.
    """

def quats_to_r6d(quats: typing.Annotated[numpy.typing.ArrayLike, numpy.float64]) -> numpy.typing.NDArray[numpy.float64]:
    """
    6-D rotations [R[:,0]; R[:,1]] of (N, 4) xyzw quaternions.
    """

def r6d_to_quats(r6d: typing.Annotated[numpy.typing.ArrayLike, numpy.float64]) -> numpy.typing.NDArray[numpy.float64]:
    """
    xyzw quaternions (w >= 0) of (N, 6) 6-D rotations, by Gram-Schmidt.
    """

def reach_build(robot: ReachRobot, options: dict, progress: typing.Any = None) -> tuple[ReachMapCore, list]:
    """
    Builds a reachability map (docs/reach.md); returns (map, phases).
    """

def reach_orientation_bins(
    n: typing.SupportsInt | typing.SupportsIndex, quat: typing.Annotated[numpy.typing.ArrayLike, numpy.float64]
) -> numpy.typing.NDArray[numpy.int32]:
    """
    Orientation bin of each xyzw quaternion (docs/reach.md).
    """

def reach_orientation_grid(n: typing.SupportsInt | typing.SupportsIndex) -> dict: ...
def savgol_filter(
    x: typing.Annotated[numpy.typing.ArrayLike, numpy.float64],
    window: typing.SupportsInt | typing.SupportsIndex,
    polyorder: typing.SupportsInt | typing.SupportsIndex,
) -> numpy.typing.NDArray[numpy.float64]:
    """
    Savitzky-Golay filter of a 1-D signal, scipy mode 'interp'.
    """

def segment_signatures(
    labels: typing.Annotated[numpy.typing.ArrayLike, numpy.int8],
    boundaries: collections.abc.Sequence[typing.SupportsInt | typing.SupportsIndex],
    stable_fraction: typing.SupportsFloat | typing.SupportsIndex,
) -> tuple:
    """
    Step 1.7: (bounds (S, 2), signatures (S, 3)) of the segments.
    """

FILTER_DEFAULTS: dict = {"max_modes": 3, "angle_threshold": 0.3490658503988659, "distance_threshold": 0.05}
IK_DEFAULTS: dict = {"max_iterations": 100, "position_tolerance": 0.001, "orientation_tolerance": 0.01}
KEYPOSE_DIM: int = 11
PRIMITIVES: tuple = ("grasp", "release", "detach", "interact", "land")
with_reach: bool = True
