import numpy as np
import pytest

from verigan._errors import InputError
from verigan.networks import PUBLISHED_INPUT_SCALE, load_nnet
from verigan.networks.embedded import NAMES, embedded_controller, embedded_generator, embedded_record
from verigan.observations.render import default_params_sha256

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


def test_shipped_networks_were_trained_on_the_current_renderer():
    """Each shipped record names the renderer parameters its training renders were made with; a calibration
    change (a new ``renderer_params.json``) makes this fail until the networks are retrained."""
    current = default_params_sha256()
    for name in NAMES:
        trained_on = embedded_record(name)["renders"]["renderer_params"]["sha256"]
        assert trained_on == current, (
            f"{name} was trained on renders of renderer parameters {trained_on[:12]}..., the renderer's are now "
            f"{current[:12]}...: retrain the shipped networks (README, 'Training your own networks')"
        )
