"""Networks: the `Network` type, its file formats (NNet, ONNX, PyTorch) and composition."""

from verigan.networks.network import Network as Network
from verigan.networks.nnet import PUBLISHED_INPUT_SCALE as PUBLISHED_INPUT_SCALE
from verigan.networks.nnet import load_nnet as load_nnet
from verigan.networks.nnet import save_nnet as save_nnet
from verigan.networks.nnet import scale_inputs as scale_inputs
