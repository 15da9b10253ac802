"""verigan: formal closed-loop guarantees for image-based neural-network controllers via generative models."""

from verigan._errors import DependencyError as DependencyError
from verigan._errors import InputError as InputError
from verigan._errors import ProblemError as ProblemError
from verigan._errors import StoreError as StoreError
from verigan._errors import VeriganError as VeriganError
from verigan.networks.network import Network as Network

__version__ = "0.1.0"
