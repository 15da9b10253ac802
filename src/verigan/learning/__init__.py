"""Training (torch lives here): the TinyTaxiNet controller, the conditional DCGAN and the MLP generators.

Loading the shipped weights does not need this package: see `verigan.networks.embedded`.
"""

from verigan.learning._training import RunDirectory as RunDirectory
from verigan.learning._training import TrainingData as TrainingData
from verigan.learning._training import read_training_data as read_training_data
from verigan.learning._training import write_grid_png as write_grid_png
from verigan.learning.cgan import Discriminator as Discriminator
from verigan.learning.cgan import Generator as Generator
from verigan.learning.cgan import load_gan as load_gan
from verigan.learning.cgan import orthogonal_regularizer as orthogonal_regularizer
from verigan.learning.cgan import save_gan as save_gan
from verigan.learning.cgan import train_gan as train_gan
from verigan.learning.controller import controller_mae as controller_mae
from verigan.learning.controller import train_controller as train_controller
from verigan.learning.distill import distill as distill
from verigan.learning.profiles import PROFILES as PROFILES
from verigan.learning.profiles import STATE_STD as STATE_STD
from verigan.learning.profiles import get_profile as get_profile
