"""The diffusion policies (docs/policy.md): the plain Diffusion Policy baseline (DP) and the
keypose-guided DP (KP), whose condition tokens are the observation concatenated with a keypose.

Configuration and presets (:class:`PolicyConfig`, :data:`PRESETS`), training windows
(:func:`load_policy_dataset`, :class:`PolicyWindows`, a PyTorch dataset for one's own training
loop), the PyTorch denoiser (:class:`DiffusionTransformer`), training (:func:`train_policy`),
export to the weight file (:func:`export_policy`), the C++ engine (:class:`Policy`) with its
PyTorch twin (:class:`TorchPolicy`) and the offline assessment (:func:`assess_policy`).
PyTorch is imported only by the parts that need it.
"""

from ..layout import ACTION_DIM
from .config import KINDS, PRESETS, PolicyConfig
from .dataset import PolicyDataset, PolicyWindows, load_policy_dataset, window_indices
from .engine import Policy, TorchPolicy
from .export import POLICY_MODEL, export_policy

__all__ = [
    "ACTION_DIM",
    "KINDS",
    "POLICY_MODEL",
    "PRESETS",
    "DiffusionTransformer",
    "Policy",
    "PolicyConfig",
    "PolicyDataset",
    "PolicyTrainConfig",
    "PolicyWindows",
    "TorchPolicy",
    "assess_policy",
    "export_policy",
    "load_policy_dataset",
    "train_policy",
    "window_indices",
]


def __getattr__(name):
    # Lazy: the model and the training loop import torch.
    if name == "DiffusionTransformer":
        from .model import DiffusionTransformer

        return DiffusionTransformer
    if name in ("train_policy", "PolicyTrainConfig", "load_policy_checkpoint"):
        from . import training

        return getattr(training, name)
    if name == "assess_policy":
        from .assess import assess_policy

        return assess_policy
    raise AttributeError(f"module 'keypose.policy' has no attribute {name!r}")
