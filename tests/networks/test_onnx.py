import dataclasses
import io
import warnings

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from tests._float32 import assert_close_to_exact, evaluation_error_bound
from tests._nets import random_network
from tests._shared import published
from verigan import InputError
from verigan.networks import Network, load_nnet, load_onnx, save_nnet, save_onnx


def _same_network(a: Network, b: Network):
    assert a.layer_sizes == b.layer_sizes
    for x, y in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        np.testing.assert_array_equal(x, y)
    for name in ("input_offset", "input_scale", "output_offset", "output_scale"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert (a.domain is None) == (b.domain is None)
    if a.domain is not None:
        np.testing.assert_array_equal(a.domain[0], b.domain[0])
        np.testing.assert_array_equal(a.domain[1], b.domain[1])


def _with_everything(rng) -> Network:
    base = random_network(rng, [3, 6, 5, 2])
    return Network(
        base.weights,
        base.biases,
        [0.1, 0.2, 0.3],
        [2.0, 3.0, 4.0],
        [0.5, -1.5],
        [7.0, 0.25],
        domain=([-1.0, -2.0, -np.inf], [2.0, np.inf, 3.0]),
    )


def _run(path, x, dtype):
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return session.run(None, {session.get_inputs()[0].name: x.astype(dtype)})[0]


def test_nnet_onnx_nnet_is_bit_exact(rng, tmp_path):
    net = load_nnet(published("TinyTaxiNet.nnet"))
    save_onnx(net, tmp_path / "t.onnx", dtype="float64")
    back = load_onnx(tmp_path / "t.onnx")
    _same_network(net, back)
    save_nnet(back, tmp_path / "t.nnet")
    _same_network(net, load_nnet(tmp_path / "t.nnet"))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_round_trip_keeps_transforms_and_domain(rng, tmp_path, dtype):
    net = _with_everything(rng)
    save_onnx(net, tmp_path / "n.onnx", dtype=dtype)
    back = load_onnx(tmp_path / "n.onnx")
    if dtype == "float64":
        _same_network(net, back)
    else:
        rounded = [np.float32(w).astype(np.float64) for w in net.weights]
        for a, b in zip(rounded, back.weights, strict=True):
            np.testing.assert_array_equal(a, b)
    x = rng.normal(0, 3, size=(200, 3))
    if dtype == "float64":
        np.testing.assert_array_equal(back.evaluate(x), net.evaluate(x))
    else:  # only the weights and transforms are rounded: within the float32 bound, which counts that and more
        assert_close_to_exact(back.evaluate(x), net, x, np.float32)


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_onnxruntime_agrees_with_evaluate(rng, tmp_path, dtype):
    net = _with_everything(rng)
    save_onnx(net, tmp_path / "n.onnx", dtype=dtype)
    x = rng.normal(0, 3, size=(500, 3))
    y = _run(tmp_path / "n.onnx", x, dtype)
    assert y.dtype == np.dtype(dtype)
    assert_close_to_exact(y, net, x, dtype)
    assert_close_to_exact(net.evaluate(x, dtype=np.dtype(dtype)), net, x, dtype)


def _tinytaxinet_float32(rng, tmp_path):
    """TinyTaxiNet as its float32 ONNX file holds it, and float32 inputs (as float64 arrays)."""
    save_onnx(load_nnet(published("TinyTaxiNet.nnet")), tmp_path / "t.onnx")
    net = load_onnx(tmp_path / "t.onnx")
    x = rng.uniform(-0.2, 1.2, size=(300, 128)).astype(np.float32).astype(np.float64)
    return net, x


def test_onnxruntime_agrees_on_tinytaxinet(rng, tmp_path):
    """onnxruntime and numpy, each in float32, are within the forward error bound (tests/_float32.py) of the
    exact value, whatever kernels the CPU runs (a fixed 1e-6 failed on an AMD EPYC: 7.8e-5 on outputs ≈ 20)."""
    net, x = _tinytaxinet_float32(rng, tmp_path)
    assert_close_to_exact(_run(tmp_path / "t.onnx", x, np.float32), net, x)
    assert_close_to_exact(net.evaluate(x, dtype=np.float32), net, x)


def test_float32_bound_on_tinytaxinet_is_small_and_catches_a_changed_weight(rng, tmp_path):
    """The bound is far below the outputs (under 1 % of their mean magnitude), and a file with one weight
    changed by a relative 1e-3 falls outside it: the comparison above can fail."""
    net, x = _tinytaxinet_float32(rng, tmp_path)
    bound = evaluation_error_bound(net, x)
    assert np.all(bound.max(axis=0) < 0.01 * np.abs(net.evaluate(x)).mean(axis=0))
    # The last layer's weight with the largest effect on the outputs at these inputs, times 1 + 1e-3.
    assert not net.has_transforms
    hidden = Network(net.weights[:-1], net.biases[:-1], domain=net.domain).evaluate(x)
    last = net.weights[-1].copy()
    i, j = np.unravel_index(np.argmax(np.abs(last) * np.maximum(hidden, 0).max(axis=0)), last.shape)
    last[i, j] *= 1 + 1e-3
    changed = dataclasses.replace(net, weights=(*net.weights[:-1], last))
    save_onnx(changed, tmp_path / "changed.onnx")
    with pytest.raises(AssertionError, match="beyond the forward error bound"):
        assert_close_to_exact(_run(tmp_path / "changed.onnx", x, np.float32), net, x)


def test_reads_what_pytorch_exports(rng, tmp_path):
    torch = pytest.importorskip("torch")
    gen = torch.Generator().manual_seed(3)
    module = torch.nn.Sequential(
        torch.nn.Flatten(),
        torch.nn.Linear(128, 16),
        torch.nn.ReLU(),
        torch.nn.Linear(16, 8),
        torch.nn.ReLU(),
        torch.nn.Linear(8, 2),
    ).double()
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=torch.float64))
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            (torch.zeros(1, 8, 16, dtype=torch.float64),),
            buffer,
            dynamo=False,
            input_names=["x"],
            output_names=["y"],
            dynamic_axes={"x": {0: "N"}},
        )
    (tmp_path / "m.onnx").write_bytes(buffer.getvalue())
    net = load_onnx(tmp_path / "m.onnx")
    assert net.layer_sizes == (128, 16, 8, 2)
    linears = [m for m in module if isinstance(m, torch.nn.Linear)]
    for w, lin in zip(net.weights, linears, strict=True):
        np.testing.assert_array_equal(w, lin.weight.detach().numpy())
    x = rng.uniform(0, 1, size=(40, 8, 16))
    expected = module(torch.from_numpy(x)).detach().numpy()
    np.testing.assert_allclose(net.evaluate(x.reshape(40, -1)), expected, rtol=0, atol=1e-12)


# --- hand-built graphs -----------------------------------------------------------------------------------


def _model(nodes, inits, in_shape, out_shape, *, inputs=None, outputs=None):
    inputs = inputs or [helper.make_tensor_value_info("x", TensorProto.DOUBLE, in_shape)]
    outputs = outputs or [helper.make_tensor_value_info("y", TensorProto.DOUBLE, out_shape)]
    inits = [numpy_helper.from_array(np.asarray(v), name) for name, v in inits.items()]
    graph = helper.make_graph(nodes, "g", inputs, outputs, inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    return model


def _save(model, path):
    path.write_bytes(model.SerializeToString())
    return path


def _node(op, inputs, output, name=None, **attrs):
    return helper.make_node(op, inputs, [output], name=name or f"{op.lower()}_{output}", **attrs)


def test_gemm_variants_matmul_and_inner_affine_ops(rng, tmp_path):
    w1 = rng.normal(size=(4, 5))  # transB=0: (n_in, n_out)
    b1 = rng.normal(size=5)
    w2 = rng.normal(size=(3, 5))  # transB=1: (n_out, n_in)
    b2 = rng.normal(size=(1, 3))
    w3 = rng.normal(size=(3, 2))  # MatMul, then Add = bias
    b3 = rng.normal(size=2)
    m, d, s = rng.uniform(0.5, 2, size=5), rng.uniform(0.5, 2, size=3), rng.normal(size=3)
    nodes = [
        _node("Constant", [], "half", value=numpy_helper.from_array(np.array(0.5), "half")),
        _node("Flatten", ["x"], "f", axis=1),
        _node("Identity", ["f"], "i"),
        _node("Sub", ["i", "half"], "u"),
        _node("Gemm", ["u", "w1", "b1"], "g1", alpha=2.0, beta=0.5),
        _node("Mul", ["g1", "m"], "g1m"),
        _node("Relu", ["g1m"], "r1"),
        _node("Div", ["r1", "two"], "r1d"),
        _node("Gemm", ["r1d", "w2", "b2"], "g2", transB=1),
        _node("Relu", ["g2"], "r2"),
        _node("Sub", ["s", "r2"], "r2s"),  # constant - data
        _node("Reshape", ["r2s", "shape"], "r2r"),
        _node("MatMul", ["r2r", "w3"], "g3"),
        _node("Add", ["g3", "b3"], "g3b"),
        _node("Mul", ["g3b", "ten"], "y"),
    ]
    inits = dict(w1=w1, b1=b1, w2=w2, b2=b2, w3=w3, b3=b3, m=m, two=np.array(2.0), s=s, ten=np.array([10.0, 0.1]))
    inits["shape"] = np.array([-1, 3], dtype=np.int64)
    inits["d"] = d
    path = _save(_model(nodes, inits, ["N", 2, 2], ["N", 2]), tmp_path / "g.onnx")
    net = load_onnx(path)
    assert net.layer_sizes == (4, 5, 3, 2)
    np.testing.assert_array_equal(net.input_offset, np.full(4, 0.5))
    np.testing.assert_array_equal(net.output_scale, [10.0, 0.1])
    np.testing.assert_array_equal(net.output_offset, np.zeros(2))  # the MatMul's Add is its bias
    x = rng.normal(size=(60, 2, 2))
    np.testing.assert_allclose(net.evaluate(x.reshape(60, 4)), _run(path, x, np.float64).reshape(60, 2), atol=1e-12)


def test_clip_at_input_becomes_domain_and_trailing_relu_gets_identity_layer(rng, tmp_path):
    w = rng.normal(size=(2, 3))
    nodes = [
        _node("Clip", ["x", "lo", "hi"], "c"),
        _node("Gemm", ["c", "w"], "g", transB=1),
        _node("Relu", ["g"], "y"),
    ]
    path = _save(_model(nodes, dict(w=w, lo=np.array(0.0), hi=np.array(1.0)), ["N", 3], ["N", 2]), tmp_path / "c.onnx")
    net = load_onnx(path)
    np.testing.assert_array_equal(net.domain[0], np.zeros(3))
    np.testing.assert_array_equal(net.domain[1], np.ones(3))
    assert net.layer_sizes == (3, 2, 2)
    x = rng.normal(0, 2, size=(80, 3))
    np.testing.assert_allclose(net.evaluate(x), _run(path, x, np.float64), rtol=0, atol=1e-12)


def test_linear_ops_without_relu_between_are_fused(rng, tmp_path):
    w1, w2 = rng.normal(size=(3, 4)), rng.normal(size=(4, 2))
    nodes = [_node("MatMul", ["x", "w1"], "a"), _node("MatMul", ["a", "w2"], "y")]
    path = _save(_model(nodes, dict(w1=w1, w2=w2), ["N", 3], ["N", 2]), tmp_path / "f.onnx")
    net = load_onnx(path)
    assert net.layer_sizes == (3, 2)
    x = rng.normal(size=(10, 3))
    np.testing.assert_allclose(net.evaluate(x), x @ w1 @ w2, rtol=0, atol=1e-12)


def _simple(extra_nodes=(), extra_inits=None, *, w=None, first_input="x", in_shape=("N", 3)):
    w = np.ones((2, 3)) if w is None else w
    nodes = [*extra_nodes, _node("Gemm", [first_input, "w"], "y", name="dense", transB=1)]
    return _model(nodes, {"w": w, **(extra_inits or {})}, list(in_shape), ["N", 2])


@pytest.mark.parametrize(
    ("model", "message"),
    [
        (
            _simple([_node("Tanh", ["x"], "t", name="act0")], first_input="t"),
            r"unsupported op Tanh \(node 'act0' \(Tanh\)\)",
        ),
        (_simple(w=np.full((2, 3), np.nan)), "initializer .w. contains NaN"),
        (_simple(w=np.ones((2, 4))), r"weight has shape \(2, 4\), but the data has 3 features"),
        (_simple(in_shape=("N", 3, 1)), "Gemm takes"),
        (_simple(in_shape=("N",)), "expected \\(batch, features...\\)"),
        (
            _simple([_node("Add", ["x", "x"], "a", name="twice")], first_input="a"),
            "node 'twice' \\(Add\\): operand 'x' is not a constant",
        ),
        (
            _simple([_node("Div", ["x", "z"], "a", name="d0")], {"z": np.zeros(3)}, first_input="a"),
            "division by zero",
        ),
        (
            _simple([_node("Div", ["k", "x"], "a", name="inv")], {"k": np.ones(3)}, first_input="a"),
            "not affine",
        ),
        (
            _simple([_node("Add", ["x", "v"], "a", name="wide")], {"v": np.ones(4)}, first_input="a"),
            "constant of shape \\(4,\\) does not fit",
        ),
        (
            _simple([_node("Reshape", ["x", "s"], "a", name="rs")], {"s": np.array([3, -1])}, first_input="a"),
            "must keep the batch dimension",
        ),
    ],
)
def test_refusals_name_file_and_problem(tmp_path, model, message):
    path = _save(model, tmp_path / "bad.onnx")
    with pytest.raises(InputError, match=message) as info:
        load_onnx(path)
    assert str(path) in str(info.value)


def test_refuses_non_constant_weights_and_several_inputs_or_outputs(tmp_path):
    dbl = TensorProto.DOUBLE
    x = helper.make_tensor_value_info("x", dbl, ["N", 3])
    w = helper.make_tensor_value_info("w", dbl, [2, 3])
    y = helper.make_tensor_value_info("y", dbl, ["N", 2])
    gemm = _node("Gemm", ["x", "w"], "y", name="dense", transB=1)
    path = _save(_model([gemm], {}, None, None, inputs=[x, w], outputs=[y]), tmp_path / "two_in.onnx")
    with pytest.raises(InputError, match=r"two_in.onnx: the model needs exactly one input, it has 2"):
        load_onnx(path)
    y2 = helper.make_tensor_value_info("y2", dbl, ["N", 2])
    nodes = [gemm, _node("Relu", ["y"], "y2")]
    model = _model(nodes, {"w": np.ones((2, 3))}, None, None, inputs=[x], outputs=[y, y2])
    with pytest.raises(InputError, match="exactly one output, it has 2"):
        load_onnx(_save(model, tmp_path / "two_out.onnx"))
    # A weight computed from the data is not a constant.
    nodes = [_node("Relu", ["x"], "wx", name="make_w"), _node("MatMul", ["x", "wx"], "y", name="mm")]
    with pytest.raises(InputError, match="node 'mm' \\(MatMul\\): operand 'x' is not a constant"):
        load_onnx(_save(_model(nodes, {}, ["N", 3], ["N", 3]), tmp_path / "computed.onnx"))


def test_refuses_clip_inside_the_network(tmp_path):
    nodes = [
        _node("Gemm", ["x", "w"], "g", transB=1),
        _node("Clip", ["g", "lo", "hi"], "y", name="inner_clip"),
    ]
    model = _model(nodes, dict(w=np.ones((2, 3)), lo=np.array(0.0), hi=np.array(1.0)), ["N", 3], ["N", 2])
    with pytest.raises(InputError, match="'inner_clip' \\(Clip\\): Clip, Max and Min are supported only at the input"):
        load_onnx(_save(model, tmp_path / "clip.onnx"))


def test_refuses_missing_truncated_and_foreign_files(tmp_path, rng):
    with pytest.raises(InputError, match="absent.onnx: no such file"):
        load_onnx(tmp_path / "absent.onnx")
    save_onnx(random_network(rng, [3, 4, 2]), tmp_path / "good.onnx")
    data = (tmp_path / "good.onnx").read_bytes()
    (tmp_path / "cut.onnx").write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError, match="cut.onnx: "):
        load_onnx(tmp_path / "cut.onnx")
    (tmp_path / "text.onnx").write_text("1,2,3,\nnot onnx at all\n")
    with pytest.raises(InputError, match="text.onnx: "):
        load_onnx(tmp_path / "text.onnx")


def test_save_refuses_float32_overflow_and_bad_dtype(tmp_path):
    net = Network((np.array([[1e300]]),), (np.zeros(1),))
    with pytest.raises(InputError, match="exceeds the float32 range"):
        save_onnx(net, tmp_path / "big.onnx")
    save_onnx(net, tmp_path / "big.onnx", dtype="float64")
    with pytest.raises(InputError, match="dtype must be one of"):
        save_onnx(net, tmp_path / "x.onnx", dtype="int8")


def test_onnx_model_is_valid_and_named(rng, tmp_path):
    save_onnx(_with_everything(rng), tmp_path / "n.onnx")
    model = onnx.load(tmp_path / "n.onnx")
    onnx.checker.check_model(model, full_check=True)
    ops = [n.op_type for n in model.graph.node]
    assert ops == ["Max", "Min", "Sub", "Div", "Gemm", "Relu", "Gemm", "Relu", "Gemm", "Mul", "Add"]


def test_nnet_no_domain_sentinel_exports_to_float32(rng, tmp_path):
    big = np.finfo(np.float64).max
    net = random_network(rng, [3, 4, 2]).with_domain([-big, -1.0, -big], [big, 1.0, big])
    save_onnx(net, tmp_path / "f64.onnx", dtype="float64")
    _same_network(net, load_onnx(tmp_path / "f64.onnx"))
    save_onnx(net, tmp_path / "f32.onnx")  # ±float64 max clips no float32: written as no bound
    back = load_onnx(tmp_path / "f32.onnx")
    np.testing.assert_array_equal(back.domain[0], [-np.inf, -1.0, -np.inf])
    x = rng.normal(0, 3, size=(100, 3))
    np.testing.assert_allclose(_run(tmp_path / "f32.onnx", x, np.float32), back.evaluate(x, np.float32), atol=1e-6)
    np.testing.assert_allclose(back.evaluate(x), net.evaluate(x), rtol=0, atol=1e-6)
    save_onnx(random_network(rng, [3, 2]).with_domain([-np.inf] * 3, [np.inf] * 3), tmp_path / "none.onnx")
    assert load_onnx(tmp_path / "none.onnx").domain is None


def test_identity_of_a_constant_is_a_constant(rng, tmp_path):
    w = rng.normal(size=(2, 3))
    nodes = [_node("Identity", ["w"], "w_shared"), _node("Gemm", ["x", "w_shared"], "y", transB=1)]
    net = load_onnx(_save(_model(nodes, dict(w=w), ["N", 3], ["N", 2]), tmp_path / "i.onnx"))
    np.testing.assert_array_equal(net.weights[0], w)


def test_weights_that_overflow_when_read_are_refused_without_warnings(tmp_path):
    # Finite constants whose product (Gemm alpha, or two linear ops fused) overflows float64: one InputError
    # naming the file, no RuntimeWarning (which the strict test fixture turns into FloatingPointError).
    big = np.full((2, 3), 1e308)
    gemm = _node("Gemm", ["x", "w"], "y", name="dense", transB=1, alpha=10.0)
    path = _save(_model([gemm], {"w": big}, ["N", 3], ["N", 2]), tmp_path / "alpha.onnx")
    with pytest.raises(InputError, match="alpha.onnx: .*NaN or infinite"):
        load_onnx(path)
    nodes = [_node("MatMul", ["x", "w1"], "a"), _node("MatMul", ["a", "w2"], "y")]
    model = _model(nodes, dict(w1=np.full((3, 3), 1e308), w2=np.full((3, 2), 1e308)), ["N", 3], ["N", 2])
    with pytest.raises(InputError, match="fused.onnx: .*NaN or infinite"):
        load_onnx(_save(model, tmp_path / "fused.onnx"))
