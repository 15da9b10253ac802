"""PyTorch bridge: `Network` <-> ``torch.nn.Sequential`` of Linear and ReLU, and ``.pt`` files.

The only module of ``networks`` that imports torch (lazily, inside the functions, through `require_torch`),
so reading NNet or ONNX never loads it, and ``pip install verigan`` works without it (torch comes with the
``verigan[train]`` extra).

`to_torch` folds the input and output transforms into the first and last Linear (`Network.fused`), so the
module is a plain ``Linear, ReLU, ..., Linear`` stack. A domain becomes, by default, a leading
``Linear, ReLU`` pair that computes the clip exactly (`verigan.networks.compose.clip_layer`), fused with the
first layer; the module then computes the network's function on all inputs, and `from_torch` gives back a
network without a domain and with one more layer. ``clip_domain=False`` drops the domain instead (the
module equals the network only inside its domain).

`save_pt` saves the whole ``nn.Sequential`` (``torch.save``); `load_pt` reads it with ``weights_only=True``,
allowing only the classes Sequential, Linear, ReLU, Flatten and Identity, so loading a file never runs
arbitrary pickled code. Files holding anything else (other modules, a bare state dict) are refused.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from verigan._errors import DependencyError, InputError
from verigan._typing import Array
from verigan.networks.compose import clip_layer, clipping_domain
from verigan.networks.network import Network

DTYPES = ("float32", "float64")
INSTALL_HINT = "pip install 'verigan[train]'"


def require_torch(what: str):
    """The ``torch`` module, or a `DependencyError` saying that ``what`` needs PyTorch and how to get it."""
    try:
        import torch
    except ImportError:
        raise DependencyError(f"{what} needs PyTorch: {INSTALL_HINT}") from None
    return torch


def _torch_dtype(dtype: str):
    torch = require_torch("a PyTorch network")

    if dtype not in DTYPES:
        raise InputError(f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
    return torch.float32 if dtype == "float32" else torch.float64


def to_torch(network: Network, *, dtype: str = "float64", clip_domain: bool = True):
    """A ``torch.nn.Sequential`` of Linear and ReLU computing ``network`` (in ``dtype``).

    Arguments:
        network: the network.
        dtype: ``"float64"`` (default; the same numbers as the verifier) or ``"float32"``.
        clip_domain: represent a domain exactly by a leading Linear + ReLU (default), or drop it.

    Returns:
        The module, in eval mode, taking ``(N, n_in)`` and giving ``(N, n_out)``.
    """
    torch = require_torch("to_torch")
    from torch import nn

    tdtype = _torch_dtype(dtype)
    fused = network.fused()
    weights, biases = list(fused.weights), list(fused.biases)
    domain = clipping_domain(network)
    if domain is not None and clip_domain:
        p, q, r, t = clip_layer(*domain)
        weights[0], biases[0] = weights[0] @ r, weights[0] @ t + biases[0]
        weights.insert(0, p)
        biases.insert(0, q)
    layers: list[nn.Module] = []
    for k, (w, b) in enumerate(zip(weights, biases, strict=True)):
        linear = nn.Linear(w.shape[1], w.shape[0], dtype=tdtype)
        with torch.no_grad():
            linear.weight.copy_(torch.from_numpy(np.array(w, dtype=np.float64)))
            linear.bias.copy_(torch.from_numpy(np.array(b, dtype=np.float64)))
        layers.append(linear)
        if k < len(weights) - 1:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers).eval()


def _flat_modules(module, where: str):
    from torch import nn

    if isinstance(module, nn.Sequential):
        for name, child in module.named_children():
            yield from _flat_modules(child, f"{where}.{name}" if where else name)
    else:
        yield where, module


def from_torch(module, *, source=None) -> Network:
    """The `Network` of a ``torch.nn.Sequential`` of Linear and ReLU (float64 copies of the weights).

    Arguments:
        module: an ``nn.Sequential`` (nested ones are flattened) of ``nn.Linear`` and ``nn.ReLU``, with a
            ReLU between consecutive Linear layers at most once; ``nn.Flatten`` (``start_dim=1``) and
            ``nn.Identity`` are skipped. Consecutive Linear layers with no ReLU between are multiplied into
            one; a trailing ReLU gets an identity layer after it.
        source: the file it came from, for messages.

    Returns:
        The network, without transforms or domain. Any other layer raises `InputError` naming it.
    """
    from torch import nn

    where = f"{source}: " if source is not None else ""
    if not isinstance(module, nn.Sequential):
        raise InputError(f"{where}expected a torch.nn.Sequential of Linear and ReLU, got {type(module).__name__}")
    weights: list[Array] = []
    biases: list[Array] = []
    relu_pending, fuse_next = False, False
    for name, layer in _flat_modules(module, ""):
        if isinstance(layer, nn.Identity):
            continue
        if isinstance(layer, nn.Flatten):
            if weights or layer.start_dim not in (1, -1) or layer.end_dim != -1:
                raise InputError(f"{where}layer {name} (Flatten): only Flatten(start_dim=1) at the start is supported")
            continue
        if isinstance(layer, nn.ReLU):
            if not weights:
                raise InputError(f"{where}layer {name} (ReLU): a ReLU before the first Linear is not supported")
            relu_pending = True
            continue
        if not isinstance(layer, nn.Linear):
            raise InputError(
                f"{where}layer {name} ({type(layer).__name__}) is not supported: only Linear and ReLU "
                "(and Flatten/Identity) layers"
            )
        w = layer.weight.detach().cpu().to(dtype=_float64()).numpy().copy()
        b = (
            np.zeros(w.shape[0])
            if layer.bias is None
            else layer.bias.detach().cpu().to(dtype=_float64()).numpy().copy()
        )
        if weights and w.shape[1] != weights[-1].shape[0]:
            raise InputError(
                f"{where}layer {name} (Linear) takes {w.shape[1]} inputs, the layer before gives {weights[-1].shape[0]}"
            )
        if not (np.isfinite(w).all() and np.isfinite(b).all()):
            raise InputError(f"{where}layer {name} (Linear): weights or biases are NaN or infinite")
        if weights and not relu_pending:
            fuse_next = True
        if fuse_next:
            w_prev, b_prev = weights.pop(), biases.pop()
            w, b = w @ w_prev, w @ b_prev + b
            fuse_next = False
        weights.append(w)
        biases.append(b)
        relu_pending = False
    if not weights:
        raise InputError(f"{where}the Sequential has no Linear layer")
    if relu_pending:
        m = weights[-1].shape[0]
        weights.append(np.eye(m))
        biases.append(np.zeros(m))
    return Network(tuple(weights), tuple(biases))


def _float64():
    torch = require_torch("a PyTorch network")

    return torch.float64


_SAFE = ("Sequential", "Linear", "ReLU", "Flatten", "Identity")


def save_pt(network: Network, path, *, dtype: str = "float64", clip_domain: bool = True) -> None:
    """Save `to_torch` (``network``) with ``torch.save``; `load_pt` reads it back."""
    torch = require_torch(f"{path}: writing a .pt file")

    module = to_torch(network, dtype=dtype, clip_domain=clip_domain)
    try:
        torch.save(module, Path(path))
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e.strerror})") from None
    except RuntimeError as e:  # e.g. "Parent directory ... does not exist."
        raise InputError(f"{path}: cannot write ({_first_line(e)})") from None


def load_pt(path) -> Network:
    """Read a ``.pt`` file holding an ``nn.Sequential`` of Linear/ReLU (``weights_only=True``, safe classes).

    Returns:
        `from_torch` of the module. Errors name the file: missing, not a torch file, a class outside
        Sequential/Linear/ReLU/Flatten/Identity, a state dict instead of a module.
    """
    import pickle

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    torch = require_torch(f"{path}: reading a .pt file")
    from torch import nn

    safe = [getattr(nn, name) for name in _SAFE]
    try:
        with torch.serialization.safe_globals(safe):
            obj = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+)", str(e))
        if found:
            raise InputError(
                f"{path}: holds {found.group(1)}, which verigan does not load: only an nn.Sequential of "
                f"{', '.join(_SAFE[1:])} (loaded with weights_only=True)"
            ) from None
        raise InputError(f"{path}: not a readable torch file ({_first_line(e)})") from None
    except Exception as e:  # the unpickler raises KeyError, IndexError, ... on garbage
        text = _first_line(e)
        what = text if text == type(e).__name__ else f"{type(e).__name__}: {text}"
        raise InputError(f"{path}: not a readable torch file ({what})") from None
    if isinstance(obj, dict):
        raise InputError(
            f"{path}: holds a dict (a state dict?), not a module",
            hint="save the nn.Sequential itself (verigan.networks.torch.save_pt or torch.save(module, path))",
        )
    return from_torch(obj, source=path)


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return text.splitlines()[0] if text else type(e).__name__
