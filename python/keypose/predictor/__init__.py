"""The keypose predictor: a consistency model that proposes next-keypose candidates with
confidences in one network evaluation (docs/predictor.md).

Training data (:func:`load_training_data`), the PyTorch model (:class:`KeyposeConsistencyModel`),
training (:func:`train_predictor`), export to the weight file (:func:`export_predictor`), the C++
engine (:class:`Predictor`) with its PyTorch twin (:class:`TorchPredictor`), and the quality
measurements (:func:`assess_predictor`). PyTorch is imported only by the parts that need it.
"""

from ..layout import OBS_KEYS
from ..nn import MinMax, WeightFileError, read_weight_file, write_weight_file
from .dataset import TrainingData, load_training_data
from .engine import Candidates, Predictor, TorchPredictor
from .export import export_predictor

__all__ = [
    "OBS_KEYS",
    "Candidates",
    "MinMax",
    "Predictor",
    "TorchPredictor",
    "TrainingData",
    "WeightFileError",
    "assess_predictor",
    "export_predictor",
    "load_training_data",
    "read_weight_file",
    "train_predictor",
    "write_weight_file",
]


def __getattr__(name):
    # Lazy: the model and the training loop import torch.
    if name in ("KeyposeConsistencyModel", "PredictorConfig"):
        from . import model

        return getattr(model, name)
    if name in ("train_predictor", "TrainConfig", "load_checkpoint"):
        from . import training

        return getattr(training, name)
    if name == "assess_predictor":
        from .evaluate import assess_predictor

        return assess_predictor
    raise AttributeError(f"module 'keypose.predictor' has no attribute {name!r}")
