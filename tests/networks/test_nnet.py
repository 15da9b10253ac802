import numpy as np
import pytest

from tests._nets import random_network
from tests._shared import published
from verigan import InputError
from verigan.networks import PUBLISHED_INPUT_SCALE, Network, load_nnet, save_nnet


def test_round_trip_is_bit_exact_with_transforms(rng, tmp_path):
    base = random_network(rng, [3, 5, 4, 2])
    net = Network(base.weights, base.biases, [0.1, 0.2, 0.3], [2.0, 3.0, 4.0], 0.5, 7.0, domain=([-1] * 3, [2] * 3))
    save_nnet(net, tmp_path / "n.nnet")
    back = load_nnet(tmp_path / "n.nnet")
    for a, b in zip(net.weights + net.biases, back.weights + back.biases, strict=True):
        np.testing.assert_array_equal(a, b)
    for name in ("input_offset", "input_scale", "output_offset", "output_scale"):
        np.testing.assert_array_equal(getattr(net, name), getattr(back, name))
    x = rng.normal(0, 3, size=(30, 3))
    np.testing.assert_array_equal(net.evaluate(x), back.evaluate(x))


def test_apply_semantics_clip_and_normalise(tmp_path):
    text = "\n".join(
        [
            "// tiny",
            "1,1,1,1,",
            "1,1,",
            "0,",
            "-1.0,",
            "1.0,",
            "0.5,10.0,",
            "2.0,3.0,",
            "4.0,",
            "1.0,",
        ]
    )
    path = tmp_path / "t.nnet"
    path.write_text(text)
    net = load_nnet(path)
    # x clipped to [-1, 1], u = (x - 0.5) / 2, y = (4u + 1) * 3 + 10
    x = np.array([[-5.0], [0.0], [0.75], [9.0]])
    u = (np.clip(x, -1, 1) - 0.5) / 2
    np.testing.assert_allclose(net.evaluate(x), (4 * u + 1) * 3 + 10)
    ignored = load_nnet(path, normalization="ignore")
    np.testing.assert_allclose(ignored.evaluate(x), 4 * x + 1)
    scaled = load_nnet(path, normalization="ignore", input_scale=[2.0])
    np.testing.assert_allclose(scaled.evaluate(x), 4 * x / 2 + 1)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda ls: ls[:9], "file ends before layer 1 bias 1"),
        (lambda ls: ls[:8] + ["abc,"] + ls[9:], "'abc' is not a number"),
        (lambda ls: ls[:8] + ["nan,"] + ls[9:], "NaN or infinite"),
        (lambda ls: ls[:8] + ["1.0,2.0,"] + ls[9:], "2 values, header says 1"),
        (lambda ls: ls[:2] + ["1,2,"] + ls[3:], "layer sizes"),
        (lambda ls: ls + ["5.0,"], "data after the last layer"),
        (lambda ls: ["// only a comment"], "no data lines"),
    ],
)
def test_malformed_files_name_file_and_problem(tmp_path, edit, message):
    lines = ["// tiny", "1,1,1,1,", "1,1,", "0,", "-1.0,", "1.0,", "0.5,10.0,", "2.0,3.0,", "4.0,", "1.0,"]
    path = tmp_path / "bad.nnet"
    path.write_text("\n".join(edit(lines)) + "\n")
    with pytest.raises(InputError, match=message) as info:
        load_nnet(path)
    assert "bad.nnet" in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_nnet(tmp_path / "absent.nnet")


def test_published_files_read_with_paper_convention():
    full = load_nnet(published("full_mlp_supervised.nnet"), normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    assert full.layer_sizes == (4, 256, 256, 256, 256, 16, 8, 8, 2)
    # The adversarial file's ranges line lacks the output entry: applying its header must be refused.
    with pytest.raises(InputError, match="ranges: 4 values, expected 5"):
        load_nnet(published("full_mlp_adversarial.nnet"))
    load_nnet(published("full_mlp_adversarial.nnet"), normalization="ignore")


def test_unbounded_and_huge_domains_round_trip_and_evaluate_in_float32(rng, tmp_path):
    base = random_network(rng, [2, 3, 1])
    for domain in ((np.array([-np.inf, -1.0]), np.array([np.inf, 1.0])), None):
        net = base if domain is None else base.with_domain(*domain)
        save_nnet(net, tmp_path / "u.nnet")
        back = load_nnet(tmp_path / "u.nnet")
        x = rng.normal(size=(5, 2))
        np.testing.assert_array_equal(back.evaluate(x), net.evaluate(x))
        assert back.evaluate(x, dtype=np.float32).dtype == np.float32


def test_binary_file_named_nnet_is_refused_by_every_reader(tmp_path):
    from verigan.networks.nnet import read_header_comments

    path = tmp_path / "image.nnet"
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(range(256)))
    for read in (read_header_comments, load_nnet):
        with pytest.raises(InputError, match="image.nnet: cannot read as NNet text"):
            read(path)


def test_normalisation_that_overflows_when_fused_names_the_file(tmp_path):
    lines = ["// tiny", "1,1,1,1,", "1,1,", "0,", "-1.0,", "1.0,", "0.5,10.0,", "1e-310,3.0,", "4.0,", "1.0,"]
    path = tmp_path / "tiny_range.nnet"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="tiny_range.nnet: the header's normalisation: .* overflows float64"):
        load_nnet(path)
    lines[7] = "2.0,3.0,"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match="tiny_range.nnet: --input-scale: .* overflows float64"):
        load_nnet(path, input_scale=[1e-320])
    load_nnet(path, input_scale=[1e300])  # the domain becomes unbounded: no overflow warning (errors raise here)
