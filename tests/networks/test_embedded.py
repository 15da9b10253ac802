import numpy as np
import pytest

from verigan._errors import InputError
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.networks.embedded import embedded_controller, embedded_generator, embedded_record

STATE_LOWER, STATE_UPPER = [-1, -1, -11, -30], [1, 1, 11, 30]


def test_controller_shape_and_conventions():
    net = embedded_controller()
    assert net.layer_sizes == (128, 16, 8, 8, 2)
    assert not net.has_transforms
    assert np.array_equal(net.domain[0], np.zeros(128)) and np.array_equal(net.domain[1], np.ones(128))


@pytest.mark.parametrize("kind", ["supervised", "adversarial"])
def test_generator_shape_and_both_reading_conventions_agree(kind):
    net = embedded_generator(kind)
    assert net.layer_sizes == (4, 256, 256, 256, 256, 128)
    assert np.array_equal(net.domain[0], STATE_LOWER) and np.array_equal(net.domain[1], STATE_UPPER)
    assert np.array_equal(net.input_scale, PUBLISHED_INPUT_SCALE) and np.all(net.input_offset == 0)
    record = embedded_record(f"generator_{kind}")
    assert record["stage"] == f"distill-{kind}" and record["seed"] is not None and record["code_version"]
    rng = np.random.default_rng(0)
    x = rng.uniform(STATE_LOWER, STATE_UPPER, (50, 4))
    import importlib.resources as resources

    with resources.as_file(resources.files("verigan") / "data" / "models" / f"generator_{kind}.nnet") as path:
        ignored = load_nnet(path, normalization="ignore", input_scale=PUBLISHED_INPUT_SCALE)
    assert np.allclose(ignored.evaluate(x), net.evaluate(x), rtol=0, atol=1e-12)


def test_records_name_their_files():
    for name in ("controller", "generator_supervised", "generator_adversarial"):
        record = embedded_record(name)
        assert f"{name}.nnet" in record["files"]
        assert record["profile"] == "cpu" and "conventions" in record


def test_bad_names_are_input_errors():
    with pytest.raises(InputError, match="supervised, adversarial"):
        embedded_generator("dcgan")
    with pytest.raises(InputError, match="controller"):
        embedded_record("gan")
