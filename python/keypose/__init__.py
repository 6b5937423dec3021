"""keypose: automatic keypose labelling of robot demonstrations, with a C++17 core.

Quaternions are xyzw everywhere; frames are 0-indexed; intervals are half-open.
"""

from ._version import __version__
from .config import PRESETS, LabelConfig, preset
from .errors import ConfigError, DatasetError, KeyposeError, WorkflowError
from .geometry import quat_to_r6d, r6d_to_quat
from .labelfile import read_labels, write_labels
from .labelling import DemoLabels, Event, LabelResult, label, label_arrays
from .robomimic import RobomimicDataset
from .workflow import Workflow, WorkflowEvent, shipped_workflow

__all__ = [
    "__version__",
    "ConfigError",
    "DatasetError",
    "DemoLabels",
    "Event",
    "KeyposeError",
    "LabelConfig",
    "LabelResult",
    "PRESETS",
    "RobomimicDataset",
    "Workflow",
    "WorkflowError",
    "WorkflowEvent",
    "label",
    "label_arrays",
    "preset",
    "quat_to_r6d",
    "r6d_to_quat",
    "read_labels",
    "shipped_workflow",
    "write_labels",
]
