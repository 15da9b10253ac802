import numpy as np
import pytest

from tests._nets import random_network
from tests._shared import published
from verigan import InputError
from verigan.networks import Network, from_torch, load_nnet, load_pt, save_pt, to_torch

torch = pytest.importorskip("torch")
nn = torch.nn


def _torch_eval(module, x):
    with torch.no_grad():
        return module(torch.from_numpy(np.asarray(x, dtype=np.float64))).numpy()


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


def test_to_torch_computes_the_network_with_its_clip(rng):
    net = _with_everything(rng)
    module = to_torch(net)
    assert all(isinstance(m, (nn.Linear, nn.ReLU)) for m in module)
    x = rng.normal(0, 4, size=(300, 3))  # many inputs outside the domain
    np.testing.assert_allclose(_torch_eval(module, x), net.evaluate(x), rtol=0, atol=1e-12)
    dropped = to_torch(net, clip_domain=False)
    assert len(dropped) == 5
    inside = np.clip(x, *net.domain)
    np.testing.assert_allclose(_torch_eval(dropped, inside), net.evaluate(inside), rtol=0, atol=1e-12)
    assert to_torch(net, dtype="float32")[0].weight.dtype == torch.float32


def test_from_torch_round_trip_and_weights_kept(rng):
    net = random_network(rng, [4, 7, 3])
    back = from_torch(to_torch(net))
    for a, b in zip(net.weights + net.biases, back.weights + back.biases, strict=True):
        np.testing.assert_array_equal(a, b)


def test_from_torch_nested_flatten_fused_linears_and_trailing_relu(rng):
    gen = torch.Generator().manual_seed(5)
    module = nn.Sequential(
        nn.Flatten(),
        nn.Sequential(nn.Linear(6, 5), nn.ReLU()),
        nn.Linear(5, 4, bias=False),
        nn.Identity(),
        nn.Linear(4, 3),
        nn.ReLU(),
    ).double()
    with torch.no_grad():
        for p in module.parameters():
            p.copy_(torch.randn(p.shape, generator=gen, dtype=torch.float64))
    net = from_torch(module)
    assert net.layer_sizes == (6, 5, 3, 3)
    x = rng.normal(size=(50, 2, 3))
    np.testing.assert_allclose(net.evaluate(x.reshape(50, 6)), _torch_eval(module, x), rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("module", "message"),
    [
        (nn.Sequential(nn.Linear(3, 2), nn.Tanh()), r"layer 1 \(Tanh\) is not supported"),
        (nn.Sequential(nn.Linear(3, 2), nn.Sequential(nn.Dropout())), r"layer 1\.0 \(Dropout\)"),
        (nn.Sequential(nn.ReLU(), nn.Linear(3, 2)), "ReLU before the first Linear"),
        (
            nn.Sequential(nn.Linear(3, 2), nn.ReLU(), nn.Linear(3, 2)),
            "takes 3 inputs, the layer before gives 2",
        ),
        (nn.Sequential(nn.Linear(3, 2), nn.Flatten()), "only Flatten"),
        (nn.Sequential(), "no Linear layer"),
        (nn.Linear(3, 2), "expected a torch.nn.Sequential"),
    ],
)
def test_from_torch_refuses_other_layers(module, message):
    with pytest.raises(InputError, match=message):
        from_torch(module)


def test_from_torch_refuses_nan_weights():
    module = nn.Sequential(nn.Linear(2, 2))
    with torch.no_grad():
        module[0].weight[0, 0] = float("nan")
    with pytest.raises(InputError, match="NaN or infinite"):
        from_torch(module)


def test_save_and_load_pt(rng, tmp_path):
    net = load_nnet(published("TinyTaxiNet.nnet"))
    save_pt(net, tmp_path / "t.pt")
    back = load_pt(tmp_path / "t.pt")
    assert back.layer_sizes == (128, 256, 16, 8, 8, 2)  # the [0, 1] clip as one ReLU layer
    x = rng.uniform(-0.5, 1.5, size=(100, 128))
    np.testing.assert_allclose(back.evaluate(x), net.evaluate(x), rtol=0, atol=1e-12)


def test_load_pt_refuses_unsafe_or_foreign_content(tmp_path):
    torch.save(nn.Sequential(nn.Conv2d(1, 1, 3)), tmp_path / "conv.pt")
    with pytest.raises(InputError, match=r"conv.pt: holds torch.nn.modules.conv.Conv2d, which verigan does not load"):
        load_pt(tmp_path / "conv.pt")
    torch.save(nn.Sequential(nn.Linear(2, 2)).state_dict(), tmp_path / "state.pt")
    with pytest.raises(InputError, match="state.pt: holds a dict"):
        load_pt(tmp_path / "state.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(InputError, match="junk.pt: not a readable torch file"):
        load_pt(tmp_path / "junk.pt")
    with pytest.raises(InputError, match="absent.pt: no such file"):
        load_pt(tmp_path / "absent.pt")


def test_load_pt_refuses_garbage_that_upsets_the_unpickler(tmp_path):
    # Text junk reaches the weights-only unpickler, which raises KeyError (a memo lookup), not UnpicklingError.
    (tmp_path / "text.pt").write_text("hello world\nthis is junk\n")
    with pytest.raises(InputError, match=r"text.pt: not a readable torch file \(KeyError"):
        load_pt(tmp_path / "text.pt")


def test_save_pt_into_a_missing_folder_names_the_file(rng, tmp_path):
    with pytest.raises(InputError, match="c.pt: cannot write"):
        save_pt(random_network(rng, [2, 3, 1]), tmp_path / "absent" / "c.pt")


def test_no_clip_layer_for_the_nnet_no_domain_sentinel(rng):
    big = np.finfo(np.float64).max
    net = random_network(rng, [3, 4, 2]).with_domain([-big] * 3, [big] * 3)
    assert len(to_torch(net)) == 3


def test_torch_stays_in_networks_torch():
    import ast
    import subprocess
    import sys
    from pathlib import Path

    import verigan.networks

    for path in Path(verigan.networks.__file__).parent.glob("*.py"):
        if path.name == "torch.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            names += [node.module or ""] if isinstance(node, ast.ImportFrom) and node.level == 0 else []
            assert not any(n == "torch" or n.startswith("torch.") for n in names), f"{path.name} imports torch"
    code = "import sys, verigan.networks; print('torch' in sys.modules, 'onnx' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]
