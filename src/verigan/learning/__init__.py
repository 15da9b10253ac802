"""Training (torch lives here): the TinyTaxiNet controller, the conditional DCGAN and the MLP generators.

Loading the shipped weights does not need this package: see `verigan.networks.embedded`. The training names
are imported on first use, so the profiles (and ``verigan train --help``) do not load torch.
"""

from importlib import import_module

from verigan.learning.profiles import PROFILES as PROFILES
from verigan.learning.profiles import STATE_STD as STATE_STD
from verigan.learning.profiles import get_profile as get_profile

_LAZY = {
    "RunDirectory": "_training",
    "TrainingData": "_training",
    "read_training_data": "_training",
    "write_grid_png": "_training",
    "Discriminator": "cgan",
    "Generator": "cgan",
    "load_gan": "cgan",
    "orthogonal_regularizer": "cgan",
    "save_gan": "cgan",
    "train_gan": "cgan",
    "controller_mae": "controller",
    "train_controller": "controller",
    "distill": "distillation",
}

__all__ = ["PROFILES", "STATE_STD", "get_profile", *_LAZY]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(f"verigan.learning.{_LAZY[name]}"), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
