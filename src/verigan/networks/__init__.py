"""Networks: the `Network` type, its file formats (NNet, ONNX, PyTorch) and composition."""

from verigan.networks.compose import clip_layer as clip_layer
from verigan.networks.compose import compose as compose
from verigan.networks.network import Network as Network
from verigan.networks.nnet import PUBLISHED_INPUT_SCALE as PUBLISHED_INPUT_SCALE
from verigan.networks.nnet import load_nnet as load_nnet
from verigan.networks.nnet import save_nnet as save_nnet
from verigan.networks.nnet import scale_inputs as scale_inputs
from verigan.networks.onnx import load_onnx as load_onnx
from verigan.networks.onnx import save_onnx as save_onnx
from verigan.networks.torch import from_torch as from_torch
from verigan.networks.torch import load_pt as load_pt
from verigan.networks.torch import save_pt as save_pt
from verigan.networks.torch import to_torch as to_torch
