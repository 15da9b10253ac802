"""Read and write ONNX models of feed-forward ReLU networks (the ops PyTorch emits for MLPs).

Reading (`load_onnx`) walks the graph as one chain from its single input to its single output and accepts
Gemm (``transA=0``, ``transB`` 0 or 1, ``alpha``, ``beta``), MatMul, Add, Sub, Mul and Div by constants, Relu,
Flatten, Reshape, Identity and Constant, plus Clip (or Max/Min by constants) at the input, which becomes the
network's ``domain``. Where the elementwise affine ops sit decides what they become:

* before the first linear op (Gemm/MatMul): the input transform ``u = (x - input_offset) / input_scale``;
  ``Sub c`` then ``Div d`` (what `save_onnx` writes) are read back bit-exactly;
* after the last linear op: the output transform ``y = h * output_scale + output_offset``; ``Mul``
  then ``Add`` (what `save_onnx` writes) are read back bit-exactly;
* in between: fused into the neighbouring layer (into the rows of the layer before a Relu, into the columns
  of the layer after it); two linear ops with no Relu between are multiplied into one.

An Add right after a bias-free MatMul is that MatMul's bias (PyTorch's MatMul + Add form of ``nn.Linear``).
A Relu after the last linear op gets an identity layer after it, so the network stays affine-ReLU-affine.
Anything else (other ops, weights that are not constants, several inputs or outputs, shapes that do not fit,
NaN or infinite constants) is refused with an `InputError` naming the file, the op type and the node.

Writing (`save_onnx`): Clip (or Max/Min for per-input bounds) if the network has a domain, Sub/Div for a
non-identity input transform, Gemm (``transB=1``) + Relu per layer, Mul/Add for a non-identity output
transform, in float32 (default; what every ONNX runtime runs) or float64 (onnxruntime's CPU provider runs
every one of these ops in double; nnet -> onnx -> nnet then keeps every weight bit-exact).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verigan._errors import InputError, read_bytes
from verigan._typing import Array
from verigan.networks.network import Network

OPSET = 17
"""Opset of the files `save_onnx` writes (IR version 8, readable by onnxruntime >= 1.13)."""
IR_VERSION = 8
DTYPES = ("float32", "float64")

_ELEMENTWISE = ("Add", "Sub", "Mul", "Div")
_SHAPE_ONLY = ("Identity", "Flatten", "Reshape")


# --- the chain of ops, as read -----------------------------------------------------------------------------


@dataclass
class _Linear:
    weight: Array  # (n_out, n_in)
    bias: Array  # (n_out,)
    bias_free_matmul: bool = False


@dataclass
class _Elementwise:
    """``x -> op(x, c)`` for op in Add/Sub/Mul/Div, or ``c - x`` (``op="RSub"``); ``c`` shape ``(n,)``."""

    op: str
    constant: Array
    where: str


@dataclass
class _Relu:
    pass


@dataclass
class _Bounds:
    """Max(x, lower) / Min(x, upper) / Clip at the input."""

    lower: Array
    upper: Array
    where: str


def _where(node) -> str:
    return f"node {node.name or '(unnamed)'!r} ({node.op_type})"


class _Reader:
    """Turns a model's graph into a list of `_Linear`, `_Elementwise`, `_Relu`, `_Bounds` items."""

    def __init__(self, path: Path, model):
        self.path = path
        self.graph = model.graph
        self.constants: dict[str, np.ndarray] = {}

    def error(self, problem: str) -> InputError:
        return InputError(f"{self.path}: {problem}")

    def read(self) -> tuple[list, int, int]:
        from onnx import numpy_helper

        graph = self.graph
        for init in graph.initializer:
            self.constants[init.name] = self._to_array(numpy_helper.to_array(init), f"initializer {init.name!r}")
        for init in graph.sparse_initializer:
            raise self.error(f"sparse initializer {init.values.name!r} is not supported")
        inputs = [i for i in graph.input if i.name not in self.constants]
        if len(inputs) != 1:
            names = ", ".join(repr(i.name) for i in inputs) or "none"
            raise self.error(f"the model needs exactly one input, it has {len(inputs)} ({names})")
        if len(graph.output) != 1:
            names = ", ".join(repr(o.name) for o in graph.output) or "none"
            raise self.error(f"the model needs exactly one output, it has {len(graph.output)} ({names})")
        source = inputs[0]
        batch, features = self._input_shape(source)
        n_in = math.prod(features)
        current, shape = source.name, features
        items: list = []
        for node in graph.node:
            where = _where(node)
            if node.op_type == "Constant":
                self._constant_node(node)
                continue
            if node.op_type == "Identity" and node.input and node.input[0] in self.constants:
                self.constants[node.output[0]] = self.constants[node.input[0]]  # PyTorch's shared weights
                continue
            if node.domain not in ("", "ai.onnx"):
                raise self.error(f"unsupported op {node.domain}.{node.op_type} ({where})")
            data = [name for name in node.input if name and name not in self.constants]
            if len(node.output) != 1:
                raise self.error(f"{where}: has {len(node.output)} outputs, expected 1")
            if data != [current] or list(node.input).count(current) != 1:
                if node.op_type not in (
                    *_ELEMENTWISE,
                    "Gemm",
                    "MatMul",
                    "Relu",
                    "Clip",
                    "Max",
                    "Min",
                    *_SHAPE_ONLY,
                ):
                    raise self.error(f"unsupported op {node.op_type} ({where})")
                if current not in node.input:
                    raise self.error(
                        f"{where}: does not act on the network's data path ({current!r}); "
                        "only a single chain of ops from the input is supported"
                    )
                others = [name for name in data if name != current]
                raise self.error(
                    f"{where}: operand {others[0] if others else current!r} is not a constant "
                    "(weights must be initializers or Constant nodes)"
                )
            shape = self._node(node, where, current, shape, batch, items)
            current = node.output[0]
        if graph.output[0].name != current:
            raise self.error(f"the output {graph.output[0].name!r} is not the end of the chain of ops ({current!r})")
        n_out = math.prod(shape)
        declared = self._declared_features(graph.output[0])
        if declared is not None and math.prod(declared) != n_out:
            raise self.error(f"output {graph.output[0].name!r} is declared {declared}, the layers give {n_out}")
        return items, n_in, n_out

    def _to_array(self, value: np.ndarray, what: str) -> np.ndarray:
        if not (np.issubdtype(value.dtype, np.floating) or np.issubdtype(value.dtype, np.integer)):
            raise self.error(f"{what} has dtype {value.dtype}, expected a number type")
        if np.issubdtype(value.dtype, np.floating):
            if np.isnan(value).any():
                raise self.error(f"{what} contains NaN values")
            return value.astype(np.float64)
        return value

    def _constant_node(self, node) -> None:
        from onnx import helper, numpy_helper

        where = _where(node)
        if len(node.attribute) != 1:
            raise self.error(f"{where}: needs exactly one value attribute")
        attr = node.attribute[0]
        if attr.name == "value":
            value = numpy_helper.to_array(attr.t)
        elif attr.name in ("value_float", "value_floats", "value_int", "value_ints"):
            value = np.array(helper.get_attribute_value(attr))
        else:
            raise self.error(f"{where}: unsupported attribute {attr.name!r}")
        self.constants[node.output[0]] = self._to_array(value, where)

    def _input_shape(self, value_info) -> tuple[object, tuple[int, ...]]:
        from onnx import TensorProto

        kind = value_info.type.WhichOneof("value")
        tensor = value_info.type.tensor_type
        if kind != "tensor_type" or tensor.elem_type not in (
            TensorProto.FLOAT,
            TensorProto.DOUBLE,
            TensorProto.FLOAT16,
        ):
            raise self.error(f"input {value_info.name!r} is not a float tensor")
        dims = self._dims(value_info)
        if dims is None or len(dims) < 2:
            raise self.error(f"input {value_info.name!r} has shape {dims}; expected (batch, features...)")
        features = dims[1:]
        if any(not isinstance(d, int) or d < 1 for d in features):
            raise self.error(f"input {value_info.name!r} has shape {dims}; the feature sizes must be known")
        return dims[0], tuple(features)

    @staticmethod
    def _dims(value_info):
        tensor = value_info.type.tensor_type
        if not tensor.HasField("shape"):
            return None
        return [d.dim_value if d.HasField("dim_value") else (d.dim_param or "?") for d in tensor.shape.dim]

    def _declared_features(self, value_info):
        dims = self._dims(value_info)
        if not dims or len(dims) < 2 or any(not isinstance(d, int) for d in dims[1:]):
            return None
        return tuple(dims[1:])

    def _operand(self, node, index: int, where: str, *, optional: bool = False):
        if index >= len(node.input) or not node.input[index]:
            if optional:
                return None
            raise self.error(f"{where}: input {index + 1} is missing")
        return self.constants[node.input[index]]

    def _vector(self, value, n: int, shape: tuple[int, ...], where: str, *, bounds: bool = False) -> Array:
        """A constant broadcast over the features ``shape`` (product ``n``) as a ``(n,)`` vector.

        Only bounds (Clip/Max/Min) may be infinite.
        """
        value = self._finite(value, where, allow_inf=bounds)
        try:
            fits = np.broadcast_shapes(value.shape, (1, *shape)) == (1, *shape)
        except ValueError:
            fits = False
        if not fits:
            raise self.error(f"{where}: constant of shape {value.shape} does not fit data of shape (N, {shape})")
        return np.broadcast_to(value, (1, *shape)).reshape(n).copy()

    def _finite(self, value, where: str, *, allow_inf: bool = False) -> Array:
        value = np.asarray(value, dtype=np.float64)
        if np.isnan(value).any() or (not allow_inf and not np.isfinite(value).all()):
            raise self.error(f"{where}: constant contains NaN or infinite values")
        return value

    def _node(self, node, where, current, shape, batch, items) -> tuple[int, ...]:
        from onnx import helper

        op = node.op_type
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        n = math.prod(shape)
        if op == "Identity":
            return shape
        if op == "Flatten":
            axis = int(attrs.get("axis", 1))
            if axis < 0:
                axis += len(shape) + 1
            if axis != 1:
                raise self.error(f"{where}: Flatten with axis {attrs.get('axis')} would mix the batch dimension")
            return (n,)
        if op == "Reshape":
            return self._reshape(node, where, current, shape, batch, attrs)
        if op == "Relu":
            items.append(_Relu())
            return shape
        if op in ("Clip", "Max", "Min"):
            return self._bounds(node, where, current, shape, attrs, items)
        if op in _ELEMENTWISE:
            i = list(node.input).index(current)
            constant = self._vector(self._operand(node, 1 - i, where), n, shape, where)
            if i == 1 and op == "Div":
                raise self.error(f"{where}: dividing a constant by the data is not affine")
            kind = "RSub" if (i == 1 and op == "Sub") else op
            if kind == "Div" and np.any(constant == 0):
                raise self.error(f"{where}: division by zero")
            items.append(_Elementwise(kind, constant, where))
            return shape
        if op == "Gemm":
            if len(shape) != 1:
                raise self.error(f"{where}: Gemm takes (N, features) data, got (N, {shape}); add a Flatten")
            if list(node.input).index(current) != 0:
                raise self.error(f"{where}: the data must be Gemm's first input A")
            if int(attrs.get("transA", 0)) != 0:
                raise self.error(f"{where}: transA=1 would transpose the batch; not supported")
            b = self._operand(node, 1, where)
            if b.ndim != 2:
                raise self.error(f"{where}: weight has shape {b.shape}, expected a matrix")
            weight = b if int(attrs.get("transB", 0)) else b.T
            if weight.shape[1] != n:
                raise self.error(f"{where}: weight has shape {b.shape}, but the data has {n} features")
            weight = float(attrs.get("alpha", 1.0)) * self._finite(weight, where)
            c = self._operand(node, 2, where, optional=True)
            m = weight.shape[0]
            bias = np.zeros(m) if c is None else float(attrs.get("beta", 1.0)) * self._vector(c, m, (m,), where)
            items.append(_Linear(weight, bias))
            return (m,)
        if op == "MatMul":
            if len(shape) != 1:
                raise self.error(f"{where}: MatMul takes (N, features) data, got (N, {shape}); add a Flatten")
            if list(node.input).index(current) != 0:
                raise self.error(f"{where}: constant @ data (data as MatMul's second input) is not supported")
            b = self._operand(node, 1, where)
            if b.ndim != 2 or b.shape[0] != n:
                raise self.error(f"{where}: weight has shape {b.shape}, but the data has {n} features")
            items.append(_Linear(np.asarray(b.T, dtype=np.float64), np.zeros(b.shape[1]), bias_free_matmul=True))
            return (b.shape[1],)
        raise self.error(f"unsupported op {op} ({where})")

    def _reshape(self, node, where, current, shape, batch, attrs) -> tuple[int, ...]:
        if node.input[0] != current:
            raise self.error(f"{where}: the data must be Reshape's first input")
        target = [int(v) for v in np.asarray(self._operand(node, 1, where)).reshape(-1)]
        n = math.prod(shape)
        allow_zero = int(attrs.get("allowzero", 0))
        full_in = [batch, *shape]
        resolved = []
        for k, t in enumerate(target):
            if t == 0 and not allow_zero:
                if k >= len(full_in):
                    raise self.error(f"{where}: shape {target} copies a dimension the data does not have")
                resolved.append(full_in[k])
            else:
                resolved.append(t)
        bad = self.error(f"{where}: reshape of (N, {shape}) to {target} must keep the batch dimension first")
        if len(resolved) < 2:
            raise bad
        first, rest = resolved[0], resolved[1:]
        if not (first == batch or (first == -1 and -1 not in rest)):
            raise bad
        if any(not isinstance(d, int) or d == 0 or d < -1 for d in rest) or rest.count(-1) > 1:
            raise bad
        known = math.prod(d for d in rest if d != -1)
        if -1 in rest:
            if n % known:
                raise self.error(f"{where}: cannot reshape {n} features to {target}")
            rest = [n // known if d == -1 else d for d in rest]
        if math.prod(rest) != n:
            raise self.error(f"{where}: cannot reshape {n} features to {target}")
        return tuple(rest)

    def _bounds(self, node, where, current, shape, attrs, items) -> tuple[int, ...]:
        n = math.prod(shape)
        lower, upper = np.full(n, -np.inf), np.full(n, np.inf)
        if node.op_type == "Clip":
            if list(node.input).index(current) != 0:
                raise self.error(f"{where}: the data must be Clip's first input")
            lo = self._operand(node, 1, where, optional=True)
            hi = self._operand(node, 2, where, optional=True)
            lo = attrs.get("min") if lo is None and "min" in attrs else lo
            hi = attrs.get("max") if hi is None and "max" in attrs else hi
            if lo is not None:
                lower = self._vector(lo, n, shape, where, bounds=True)
            if hi is not None:
                upper = self._vector(hi, n, shape, where, bounds=True)
        else:
            if len(node.input) != 2:
                raise self.error(f"{where}: {node.op_type} of {len(node.input)} inputs; expected data and a constant")
            i = list(node.input).index(current)
            value = self._vector(self._operand(node, 1 - i, where), n, shape, where, bounds=True)
            if node.op_type == "Max":
                lower = value
            else:
                upper = value
        if np.any(lower > upper):
            raise self.error(f"{where}: lower bound above upper bound")
        items.append(_Bounds(lower, upper, where))
        return shape


# --- from the chain of ops to a Network --------------------------------------------------------------------


def _fold_after(layer: _Linear, e: _Elementwise) -> _Linear:
    """The layer followed by ``e``."""
    w, b, c = layer.weight, layer.bias, e.constant
    if e.op == "Add":
        return _Linear(w, b + c)
    if e.op == "Sub":
        return _Linear(w, b - c)
    if e.op == "RSub":
        return _Linear(-w, c - b)
    if e.op == "Mul":
        return _Linear(w * c[:, None], b * c)
    return _Linear(w / c[:, None], b / c)


def _fold_before(layer: _Linear, e: _Elementwise) -> _Linear:
    """``e`` followed by the layer."""
    w, b, c = layer.weight, layer.bias, e.constant
    if e.op == "Add":
        return _Linear(w, b + w @ c)
    if e.op == "Sub":
        return _Linear(w, b - w @ c)
    if e.op == "RSub":
        return _Linear(-w, b + w @ c)
    if e.op == "Mul":
        return _Linear(w * c[None, :], b)
    return _Linear(w / c[None, :], b)


def _to_network(items: list, n_in: int, n_out: int, error) -> Network:
    # The domain: bounds ops before anything else.
    lower, upper = np.full(n_in, -np.inf), np.full(n_in, np.inf)
    has_domain = False
    while items and isinstance(items[0], _Bounds):
        bounds = items.pop(0)
        lower, upper = np.maximum(lower, bounds.lower), np.minimum(upper, bounds.upper)
        has_domain = True
    if np.any(lower > upper):
        raise error("the input bounds (Clip/Max/Min) are empty in some input")
    for item in items:
        if isinstance(item, _Bounds):
            raise error(f"{item.where}: Clip, Max and Min are supported only at the input (they become the domain)")
    linear = [k for k, item in enumerate(items) if isinstance(item, _Linear)]
    if not linear:
        raise error("no Gemm or MatMul layer: nothing to read as a network")
    # An Add right after a bias-free MatMul is its bias.
    k = 0
    while k < len(items) - 1:
        item, nxt = items[k], items[k + 1]
        if isinstance(item, _Linear) and item.bias_free_matmul and isinstance(nxt, _Elementwise) and nxt.op == "Add":
            items[k] = _Linear(item.weight, item.bias + nxt.constant)
            del items[k + 1]
        k += 1
    # A Relu after the last linear op: an identity layer after it.
    while True:
        last = max(k for k, item in enumerate(items) if isinstance(item, _Linear))
        relu = next((k for k in range(last + 1, len(items)) if isinstance(items[k], _Relu)), None)
        if relu is None:
            break
        m = items[last].weight.shape[0]
        items.insert(relu + 1, _Linear(np.eye(m), np.zeros(m)))
    first = next(k for k, item in enumerate(items) if isinstance(item, _Linear))
    last = max(k for k, item in enumerate(items) if isinstance(item, _Linear))
    # Input transform u = (x - offset) / scale from the leading elementwise ops.
    offset, scale = np.zeros(n_in), np.ones(n_in)
    for item in items[:first]:
        if isinstance(item, _Relu):
            raise error("a Relu before the first Gemm/MatMul layer is not supported")
        c = item.constant
        if item.op == "Sub":
            offset = offset + c * scale
        elif item.op == "Add":
            offset = offset - c * scale
        elif item.op == "RSub":  # c - u = (x - (offset + c * scale)) / (-scale)
            offset, scale = offset + c * scale, -scale
        elif item.op == "Div":
            scale = scale * c
        else:
            if np.any(c == 0):
                raise error(f"{item.where}: multiplying the input by 0 cannot be an input transform")
            scale = scale / c
    # Output transform y = h * scale + offset from the trailing elementwise ops.
    out_offset, out_scale = np.zeros(n_out), np.ones(n_out)
    for item in items[last + 1 :]:
        c = item.constant
        if item.op == "Mul":
            if np.any(c == 0):
                raise error(f"{item.where}: multiplying the output by 0 cannot be an output transform")
            out_scale, out_offset = out_scale * c, out_offset * c
        elif item.op == "Div":
            out_scale, out_offset = out_scale / c, out_offset / c
        elif item.op == "Add":
            out_offset = out_offset + c
        elif item.op == "Sub":
            out_offset = out_offset - c
        else:
            out_scale, out_offset = -out_scale, c - out_offset
    # Layers: fuse inner elementwise ops, and linear ops with no Relu between.
    layers: list[_Linear] = []
    pending_before: list[_Elementwise] = []  # elementwise ops after a Relu, before the next linear op
    after_relu = True
    for item in items[first : last + 1]:
        if isinstance(item, _Linear):
            layer = item
            for e in reversed(pending_before):
                layer = _fold_before(layer, e)
            pending_before = []
            if layers and not after_relu:
                prev = layers.pop()
                layer = _Linear(layer.weight @ prev.weight, layer.weight @ prev.bias + layer.bias)
            layers.append(layer)
            after_relu = False
        elif isinstance(item, _Relu):
            after_relu = True
        elif after_relu:
            pending_before.append(item)
        else:
            layers[-1] = _fold_after(layers[-1], item)
    domain = (lower, upper) if has_domain and np.isfinite(np.concatenate([lower, upper])).any() else None
    try:
        return Network(
            tuple(layer.weight for layer in layers),
            tuple(layer.bias for layer in layers),
            offset,
            scale,
            out_offset,
            out_scale,
            domain=domain,
        )
    except InputError as e:
        raise error(str(e)) from None


def load_onnx(path) -> Network:
    """Read an ONNX model of a feed-forward ReLU network into a `Network` (float64).

    Arguments:
        path: the ``.onnx`` file; its input is ``(N, features...)`` (images ``(N, 8, 16)`` need a Flatten).

    Returns:
        The network; see the module docstring for which ops become the domain, transforms and layers.
        Anything unsupported raises `InputError` naming the file, the op and the node.
    """
    import onnx

    path = Path(path)
    data = read_bytes(path)
    try:
        model = onnx.load_model_from_string(data)
    except Exception as e:  # protobuf raises its own DecodeError (and others) on garbage
        raise InputError(f"{path}: not an ONNX model ({type(e).__name__})") from None
    if not model.graph.node and not model.graph.input:
        raise InputError(f"{path}: not an ONNX model (empty graph; truncated or another format?)")
    try:
        onnx.checker.check_model(model)
    except onnx.checker.ValidationError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: invalid ONNX model ({first})") from None
    reader = _Reader(path, model)
    with np.errstate(over="ignore", invalid="ignore"):  # overflowing constants are refused by `Network`
        items, n_in, n_out = reader.read()
        return _to_network(items, n_in, n_out, reader.error)


def _cast(value, dtype, what: str, path) -> np.ndarray:
    value = np.asarray(value, dtype=np.float64)
    if dtype == np.float32:
        big = np.finfo(np.float32).max
        finite = np.isfinite(value)
        if np.any(np.abs(value[finite]) > big):
            raise InputError(f"{path}: {what} exceeds the float32 range; save as float64")
    return value.astype(dtype)


def save_onnx(network: Network, path, *, dtype: str = "float32") -> None:
    """Write ``network`` as ONNX (opset 17): Clip/Max/Min, Sub/Div, Gemm + Relu, Mul/Add.

    Arguments:
        network: the network; its transforms and domain are written as separate ops, so that `load_onnx`
            gives them back unchanged.
        path: the ``.onnx`` file.
        dtype: ``"float32"`` (default; what every runtime runs) or ``"float64"`` (bit-exact round trip;
            onnxruntime's CPU provider runs it). The input and output tensors have this type.
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    if dtype not in DTYPES:
        raise InputError(f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
    np_dtype = np.float32 if dtype == "float32" else np.float64
    elem = TensorProto.FLOAT if dtype == "float32" else TensorProto.DOUBLE
    nodes, inits = [], []

    def const(name, value, what):
        inits.append(numpy_helper.from_array(_cast(value, np_dtype, what, path), name))
        return name

    current = "input"

    def step(op, operands, name, **attrs):
        nonlocal current
        out = f"{name}_out"
        nodes.append(helper.make_node(op, [current, *operands], [out], name=name, **attrs))
        current = out

    if network.domain is not None:
        lo, hi = network.domain
        if dtype == "float32":  # no finite float32 lies beyond these: clipping there is the identity
            big = float(np.finfo(np.float32).max)
            lo, hi = np.where(lo < -big, -np.inf, lo), np.where(hi > big, np.inf, hi)
        if np.isfinite(np.concatenate([lo, hi])).any():
            if np.all(lo == lo[0]) and np.all(hi == hi[0]):
                lo_name = const("domain_lower", lo[0], "domain") if np.isfinite(lo[0]) else ""
                hi_name = const("domain_upper", hi[0], "domain") if np.isfinite(hi[0]) else ""
                step("Clip", [lo_name, hi_name], "domain_clip")
            else:
                if np.any(np.isfinite(lo)):
                    step("Max", [const("domain_lower", lo, "domain")], "domain_lower_max")
                if np.any(np.isfinite(hi)):
                    step("Min", [const("domain_upper", hi, "domain")], "domain_upper_min")
    if np.any(network.input_offset != 0):
        step("Sub", [const("input_offset", network.input_offset, "input offset")], "input_sub")
    if np.any(network.input_scale != 1):
        step("Div", [const("input_scale", network.input_scale, "input scale")], "input_div")
    last = len(network.weights)
    for k, (w, b) in enumerate(zip(network.weights, network.biases, strict=True), start=1):
        step(
            "Gemm",
            [const(f"W{k}", w, f"layer {k}"), const(f"b{k}", b, f"layer {k}")],
            f"layer{k}_gemm",
            transB=1,
        )
        if k < last:
            step("Relu", [], f"layer{k}_relu")
    if np.any(network.output_scale != 1):
        step("Mul", [const("output_scale", network.output_scale, "output scale")], "output_mul")
    if np.any(network.output_offset != 0):
        step("Add", [const("output_offset", network.output_offset, "output offset")], "output_add")
    nodes[-1].output[0] = "output"
    graph = helper.make_graph(
        nodes,
        "verigan_network",
        [helper.make_tensor_value_info("input", elem, ["N", network.n_inputs])],
        [helper.make_tensor_value_info("output", elem, ["N", network.n_outputs])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="verigan")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    try:
        Path(path).write_bytes(model.SerializeToString())
    except OSError as e:
        raise InputError(f"{path}: cannot write ({e.strerror})") from None
