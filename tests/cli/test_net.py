import numpy as np
import pytest

from tests._nets import random_network
from tests._shared import published
from verigan.cli.main import main
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet, load_onnx, save_nnet, save_onnx

PUBLISHED_SCALE_ARGS = [str(s) for s in PUBLISHED_INPUT_SCALE]


def _reference_nnet(path):
    """An independent float64 NNet evaluator (standard semantics), parsed with plain numpy."""
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("//"):
            rows.append(np.array([float(v) for v in line.rstrip(",").split(",")]))
    n_layers, n_in, n_out = (int(v) for v in rows[0][:3])
    sizes = rows[1].astype(int)
    lo, hi, means, ranges = rows[3], rows[4], rows[5], rows[6]
    k = 7
    layers = []
    for i in range(n_layers):
        w = np.vstack(rows[k : k + sizes[i + 1]])
        k += sizes[i + 1]
        b = np.concatenate(rows[k : k + sizes[i + 1]])
        k += sizes[i + 1]
        layers.append((w, b))

    def evaluate(x):
        h = (np.clip(x, lo, hi) - means[:n_in]) / ranges[:n_in]
        for i, (w, b) in enumerate(layers):
            h = h @ w.T + b
            if i < n_layers - 1:
                h = np.maximum(h, 0)
        return h * ranges[n_in] + means[n_in]

    assert sizes[0] == n_in and sizes[-1] == n_out
    return evaluate


@pytest.mark.parametrize("shape", [(64, 128), (64, 8, 16)])
def test_eval_agrees_with_independent_reference(rng, tmp_path, capsys, shape):
    path = published("TinyTaxiNet.nnet")
    x = rng.uniform(0, 1, size=shape)
    np.save(tmp_path / "x.npy", x)
    assert main(["net", "eval", str(path), "--inputs", str(tmp_path / "x.npy"), "--out", str(tmp_path / "y.npy")]) == 0
    y = np.load(tmp_path / "y.npy")
    expected = _reference_nnet(path)(x.reshape(shape[0], 128))
    assert y.shape == (shape[0], 2)
    np.testing.assert_allclose(y, expected, rtol=0, atol=1e-9)


def _same_weights(a, b):
    assert a.layer_sizes == b.layer_sizes
    for x, y in zip(a.weights + a.biases, b.weights + b.biases, strict=True):
        np.testing.assert_array_equal(x, y)


def test_convert_nnet_onnx_nnet_is_bit_exact(tmp_path, capsys):
    src = published("TinyTaxiNet.nnet")
    assert main(["net", "convert", str(src), str(tmp_path / "t.onnx")]) == 0
    assert main(["net", "convert", str(tmp_path / "t.onnx"), str(tmp_path / "t.nnet")]) == 0
    original = load_nnet(src)
    _same_weights(original, load_onnx(tmp_path / "t.onnx"))
    back = load_nnet(tmp_path / "t.nnet")
    _same_weights(original, back)
    np.testing.assert_array_equal(back.domain[0], original.domain[0])
    assert "wrote" in capsys.readouterr().out


def test_convert_with_conventions_to_pt_and_float32_onnx(rng, tmp_path, capsys):
    src = published("full_mlp_supervised.nnet")
    conventions = ["--nnet-normalization", "ignore", "--input-scale", *PUBLISHED_SCALE_ARGS]
    assert main(["net", "convert", str(src), str(tmp_path / "f.pt"), *conventions]) == 0
    assert main(["net", "convert", str(src), str(tmp_path / "f.onnx"), "--dtype", "float32", *conventions]) == 0
    full = load_nnet(src, normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    x = np.column_stack([rng.uniform(-1, 1, (50, 2)), rng.uniform(-11, 11, 50), rng.uniform(-30, 30, 50)])
    np.save(tmp_path / "x.npy", x)
    assert (
        main(
            [
                "net",
                "eval",
                str(tmp_path / "f.pt"),
                "--inputs",
                str(tmp_path / "x.npy"),
                "--out",
                str(tmp_path / "y.npy"),
            ]
        )
        == 0
    )
    np.testing.assert_allclose(np.load(tmp_path / "y.npy"), full.evaluate(x), rtol=0, atol=1e-10)
    np.testing.assert_allclose(load_onnx(tmp_path / "f.onnx").evaluate(x), full.evaluate(x), rtol=0, atol=1e-3)


def test_compose_published_networks_gives_the_steering_network(rng, tmp_path, capsys):
    out = tmp_path / "phi.nnet"
    args = [
        "net", "compose",
        "--generator", str(published("supervised_mlp.nnet")),
        "--controller", str(published("TinyTaxiNet.nnet")),
        "--generator-normalization", "ignore",
        "--generator-input-scale", *PUBLISHED_SCALE_ARGS,
        "--controller-normalization", "ignore",
        "--image-scale", "0.5", "--image-shift", "0.5",
        "--coeffs", "-0.74", "-0.44",
        "--out", str(out),
    ]  # fmt: skip
    assert main(args) == 0
    phi = load_nnet(out)
    full = load_nnet(published("full_mlp_supervised.nnet"), normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    assert phi.layer_sizes == (*full.layer_sizes[:-1], 1)
    x = np.column_stack([rng.uniform(-1, 1, (1000, 2)), rng.uniform(-11, 11, 1000), rng.uniform(-30, 30, 1000)])
    np.testing.assert_allclose(phi.evaluate(x)[:, 0], full.evaluate(x) @ [-0.74, -0.44], rtol=0, atol=1e-5)


# --- bad input: one line naming the file and the problem, exit code 2, no traceback -----------------------


def _tiny_lines():
    return ["// tiny", "1,1,1,1,", "1,1,", "0,", "-1.0,", "1.0,", "0.5,10.0,", "2.0,3.0,", "4.0,", "1.0,"]


def _check_error(capsys, argv, *fragments):
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("verigan: error: "), err
    for fragment in fragments:
        assert fragment.lower() in lines[0].lower(), err


@pytest.mark.parametrize(
    ("lines", "problem"),
    [
        (_tiny_lines()[:8], "file ends before layer 1 weight row 1 (truncated?)"),
        (_tiny_lines()[:8] + ["1.0,2.0,"] + _tiny_lines()[9:], "2 values, header says 1"),
        (_tiny_lines()[:8] + ["abc,"] + _tiny_lines()[9:], "'abc' is not a number"),
        (_tiny_lines()[:8] + ["nan,"] + _tiny_lines()[9:], "NaN or infinite"),
        (_tiny_lines()[:8] + ["inf,"] + _tiny_lines()[9:], "NaN or infinite"),
    ],
)
def test_bad_nnet_files(tmp_path, capsys, lines, problem):
    path = tmp_path / "bad.nnet"
    path.write_text("\n".join(lines) + "\n")
    _check_error(capsys, ["net", "info", str(path)], str(path), problem)
    _check_error(capsys, ["net", "convert", str(path), str(tmp_path / "out.onnx")], str(path), problem)


def test_missing_files(tmp_path, capsys):
    for name in ("absent.nnet", "absent.onnx", "absent.pt"):
        _check_error(capsys, ["net", "info", str(tmp_path / name)], str(tmp_path / name), "no such file")


def test_unsupported_onnx_op(tmp_path, capsys):
    from onnx import TensorProto, helper, numpy_helper

    nodes = [
        helper.make_node("Conv", ["x", "w"], ["c"], name="conv1"),
        helper.make_node("Flatten", ["c"], ["y"], name="flat"),
    ]
    graph = helper.make_graph(
        nodes,
        "g",
        [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 1, 8, 16])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 36])],
        [numpy_helper.from_array(np.ones((1, 1, 3, 3), np.float32), "w")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "conv.onnx"
    path.write_bytes(model.SerializeToString())
    _check_error(capsys, ["net", "info", str(path)], str(path), "unsupported op Conv", "'conv1'")


def test_compose_mismatches(rng, tmp_path, capsys):
    save_nnet(random_network(rng, [4, 6, 3]), tmp_path / "g.nnet")
    save_onnx(random_network(rng, [5, 2]), tmp_path / "c.onnx")
    save_onnx(random_network(rng, [3, 2]), tmp_path / "c3.onnx")
    save_onnx(random_network(rng, [3, 3]), tmp_path / "c33.onnx")
    base = ["net", "compose", "--generator", str(tmp_path / "g.nnet"), "--out", str(tmp_path / "o.nnet")]
    _check_error(
        capsys,
        [*base, "--controller", str(tmp_path / "c.onnx")],
        f"generator {tmp_path / 'g.nnet'} has 3 outputs",
        f"controller {tmp_path / 'c.onnx'} takes 5 inputs",
    )
    _check_error(
        capsys,
        [*base, "--controller", str(tmp_path / "c33.onnx"), "--coeffs", "1", "2"],
        f"control law has 2 coefficients per output, but controller {tmp_path / 'c33.onnx'} has 3 outputs",
    )
    _check_error(
        capsys,
        [*base, "--controller", str(tmp_path / "c3.onnx"), "--generator-input-scale", "1", "2"],
        "--input-scale has 2 values, the network has 4 inputs",
    )


def test_convert_refuses_unknown_format_and_bad_inputs_array(rng, tmp_path, capsys):
    save_nnet(random_network(rng, [3, 2]), tmp_path / "n.nnet")
    _check_error(
        capsys,
        ["net", "convert", str(tmp_path / "n.nnet"), str(tmp_path / "n.h5")],
        "n.h5",
        "unknown network format",
    )
    before = (tmp_path / "n.nnet").read_bytes()
    _check_error(
        capsys, ["net", "convert", str(tmp_path / "n.nnet"), str(tmp_path / "." / "n.nnet")], "n.nnet", "is IN itself"
    )
    assert (tmp_path / "n.nnet").read_bytes() == before
    np.save(tmp_path / "x.npy", np.zeros((4, 5)))
    _check_error(
        capsys,
        [
            "net",
            "eval",
            str(tmp_path / "n.nnet"),
            "--inputs",
            str(tmp_path / "x.npy"),
            "--out",
            str(tmp_path / "y.npy"),
        ],
        "x.npy: shape (4, 5)",
    )


def test_convert_infinite_domain_to_nnet(rng, tmp_path, capsys):
    net = random_network(rng, [3, 4, 2]).with_domain([-1.0, -np.inf, 0.0], [np.inf, 2.0, 1.0])
    save_onnx(net, tmp_path / "d.onnx", dtype="float64")
    assert main(["net", "convert", str(tmp_path / "d.onnx"), str(tmp_path / "d.nnet")]) == 0
    back = load_nnet(tmp_path / "d.nnet")
    x = rng.normal(0, 3, size=(100, 3))
    np.testing.assert_array_equal(back.evaluate(x), net.evaluate(x))


def test_compose_notes_the_flux_convention_with_its_own_option_names(tmp_path, capsys):
    args = ["net", "compose", "--generator", str(published("supervised_mlp.nnet"))]
    args += ["--controller", str(published("TinyTaxiNet.nnet")), "--out", str(tmp_path / "o.nnet")]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "--generator-normalization ignore --generator-input-scale 1 1 6.366468343804353" in err


def test_eval_refuses_npz_and_complex_inputs_and_unwritable_out(rng, tmp_path, capsys):
    save_nnet(random_network(rng, [3, 2]), tmp_path / "n.nnet")
    base = ["net", "eval", str(tmp_path / "n.nnet"), "--out", str(tmp_path / "y.npy"), "--inputs"]
    np.savez(tmp_path / "x.npz", a=np.zeros((4, 3)))
    (tmp_path / "x.npz").rename(tmp_path / "archive.npy")
    _check_error(capsys, [*base, str(tmp_path / "archive.npy")], "archive.npy: an .npz archive")
    np.save(tmp_path / "c.npy", np.ones((4, 3), dtype=complex))
    _check_error(capsys, [*base, str(tmp_path / "c.npy")], "c.npy: dtype complex128 is not a real number type")
    np.save(tmp_path / "x.npy", np.zeros((4, 3)))
    good = ["net", "eval", str(tmp_path / "n.nnet"), "--inputs", str(tmp_path / "x.npy"), "--out"]
    _check_error(capsys, [*good, str(tmp_path / "absent" / "y.npy")], "y.npy: cannot write")
    assert main([*good, str(tmp_path / "y.out")]) == 0  # written under exactly that name
    assert np.load(tmp_path / "y.out").shape == (4, 2)


def test_binary_or_garbage_network_files_are_one_line_errors(tmp_path, capsys):
    png = b"\x89PNG\r\n\x1a\n" + bytes(range(256))
    (tmp_path / "image.nnet").write_bytes(png)
    _check_error(capsys, ["net", "info", str(tmp_path / "image.nnet")], "image.nnet: cannot read as NNet text")
    (tmp_path / "text.pt").write_text("hello world\nthis is junk\n")
    _check_error(capsys, ["net", "info", str(tmp_path / "text.pt")], "text.pt: not a readable torch file")
