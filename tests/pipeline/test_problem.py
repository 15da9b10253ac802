"""Problem files: the defaults, the examples, and one test per refusal (each names the file and the key)."""

from __future__ import annotations

import math

import pytest

from tests._shared import published
from tests.pipeline._fixtures import write_networks, write_problem
from verigan._errors import ProblemError
from verigan.pipeline.networks import load_networks
from verigan.pipeline.problem import Settings, embedded_problem, load_problem


def test_defaults_match_the_embedded_problem(tmp_path):
    write_networks(tmp_path)
    path = tmp_path / "p.toml"
    path.write_text('generator = "gen.nnet"\ncontroller = "ctrl.nnet"\n')
    p, e = load_problem(path), embedded_problem()
    assert p.grid == e.grid == (64, 64)
    assert p.state_lower == (-11.0, -30.0) and p.state_upper == (11.0, 30.0)
    assert p.safe_lower == (-10.0, -math.inf) and p.coeffs == (-0.74, -0.44)
    assert p.settings == Settings()
    assert p.generator.file == str(tmp_path / "gen.nnet")
    nets = load_networks(p)
    assert nets.control.n_inputs == 4 and nets.control.n_outputs == 1
    assert set(nets.sources) == {"generator", "controller"}


def test_examples_load():
    taxi = load_problem("examples/taxi.toml")
    assert taxi.generator.embedded and taxi.settings == Settings()
    assert taxi.grid == (64, 64) and taxi.dynamics == "taxi"


def test_published_example_reads_the_full_network():
    published("full_mlp_supervised.nnet")
    p = load_problem("examples/published.toml")
    assert p.network is not None and p.network.nnet_normalization == "ignore"
    nets = load_networks(p)
    assert nets.control.n_outputs == 1 and nets.generator is None


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("colour = 3", "unknown key colour"),
        ('latent_bound = "big"', "latent_bound: must be a number"),
        ('coeffs = [1, "a"]', "coeffs: must be a list of numbers"),
        ("dynamics = 3", "dynamics must be a string"),
        ('dynamics = "nowhere"', 'expected "taxi"'),
        ('dynamics = "missing.py:f"', "dynamics: file .*missing.py not found"),
        ('dynamics = "verigan_no_such_module:f"', "cannot import verigan_no_such_module"),
        ('dynamics = "math:no_such_function"', "math has no function 'no_such_function'"),
        ('network = "gen.nnet"', "either `network` or `generator` and `controller`"),
        ("latent_bound = -1.0", "latent_bound -1.0 must be positive"),
        ("latent_bound = inf", "latent_bound inf must be positive and finite"),
        ("image_scale = nan", "image_scale nan must be finite"),
        ("image_shift = -inf", "image_shift -inf must be finite"),
        ("coeffs = [nan, 1.0]", r"coeffs \[nan, 1.0\] must be finite"),
    ],
)
def test_top_level_refusals(tmp_path, extra, message):
    path = write_problem(tmp_path, extra)
    with pytest.raises(ProblemError, match=message) as e:
        load_problem(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("[state]\ngrid = [4]", "state.grid: must be a list of 2 integers"),
        ("[state]\ngrid = [0, 4]", "state.grid .* must be positive"),
        ("[state]\ngrid = [100000000, 4]", "state.grid .* at most 4096 a side"),
        ("[state]\nlower = [1, 0]\nupper = [0, 1]", "state.lower .* must be finite and below"),
        ("[state]\nsize = 3", "unknown key state.size"),
        ("[initial]\nlower = [1, 1]\nupper = [0, 0]", "initial.lower .* exceeds"),
        ("[initial]\nmax_steps = 1.5", "initial.max_steps: must be an integer"),
        ("[initial]\nlower = [100, 0]\nupper = [200, 1]", "the initial region .* lies outside the state box"),
        ("[failure]\nsafe_lower = [1, 1]\nsafe_upper = [0, 0]", "failure.safe_lower .* must be below"),
    ],
)
def test_table_refusals(tmp_path, table, message):
    path = write_problem(tmp_path)
    path.write_text(
        path.read_text().replace("[state]\ngrid = [4, 4]", table + "\n[state]\ngrid = [4, 4]")
        if "[state]" not in table
        else path.read_text().replace("[state]\ngrid = [4, 4]", table)
    )
    with pytest.raises(ProblemError, match=message) as e:
        load_problem(path)
    assert str(path) in str(e.value)


@pytest.mark.parametrize(
    ("settings", "message"),
    [
        ({"colour": 1}, "unknown key settings.colour"),
        ({"tol": "x"}, "settings.tol must be float"),
        ({"max_splits": 2.5}, "settings.max_splits must be int"),
        ({"tol": -1.0}, "settings.tol = -1.0 is out of range"),
        ({"grid_exit": "wrap"}, "settings.grid_exit = 'wrap' is out of range"),
        ({"tol": float("inf")}, "settings.tol = inf is out of range"),
        ({"r_max": float("inf")}, "settings.r_max = inf is out of range"),
        ({"seed": -1}, "settings.seed = -1 is out of range"),
        ({"recall_tol": 0.0}, "settings.recall_tol = 0.0 is out of range"),
        ({"recall_max_splits": -1}, "settings.recall_max_splits = -1 is out of range"),
        ({"recall_max_splits": 2.5}, "settings.recall_max_splits must be int"),
    ],
)
def test_settings_refusals(tmp_path, settings, message):
    path = write_problem(tmp_path, **settings)
    with pytest.raises(ProblemError, match=message):
        load_problem(path)


def test_network_refusals(tmp_path):
    path = write_problem(tmp_path)
    text = path.read_text()
    for old, new, message in [
        ('"gen.nnet"', '"absent.nnet"', "generator: network file .*absent.nnet not found"),
        ('"gen.nnet"', '"gen.txt"', "not found"),
        ('"gen.nnet"', '{ file = "gen.nnet", size = 1 }', "unknown key generator.size"),
        ('"gen.nnet"', '{ file = "gen.nnet", nnet_normalization = "on" }', "nnet_normalization: must be"),
        ('"gen.nnet"', "3", "generator: must be a file name or a table"),
        ('"gen.nnet"', '"embedded:controller"', "unknown embedded network"),
        ('controller = "ctrl.nnet"', "", "`generator` and `controller` go together"),
    ]:
        path.write_text(text.replace(old, new, 1))
        with pytest.raises(ProblemError, match=message):
            load_problem(path)
    (tmp_path / "gen.txt").write_text("x")
    path.write_text(text.replace('"gen.nnet"', '"gen.txt"', 1))
    with pytest.raises(ProblemError, match="unknown network format '.txt'"):
        load_problem(path)


def test_not_toml_and_missing(tmp_path):
    with pytest.raises(ProblemError, match="no such configuration file"):
        load_problem(tmp_path / "absent.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ProblemError, match="bad.toml: not valid TOML"):
        load_problem(bad)


def test_dimensions_must_chain(tmp_path, rng):
    from tests._nets import random_network
    from verigan.networks.nnet import save_nnet

    path = write_problem(tmp_path)
    save_nnet(random_network(rng, [128, 4, 3]), tmp_path / "three.nnet")
    save_nnet(random_network(rng, [100, 4, 2]), tmp_path / "small.nnet")
    save_nnet(random_network(rng, [3, 4, 128]), tmp_path / "gen3.nnet")
    text = path.read_text()
    for old, new, message in [
        ("ctrl.nnet", "three.nnet", "coeffs has 2 coefficients but controller has 3 outputs"),
        ("ctrl.nnet", "small.nnet", "generator gives 128 pixels but controller takes 100 inputs"),
        ("gen.nnet", "gen3.nnet", "generator takes 3 inputs; expected 4"),
    ]:
        path.write_text(text.replace(old, new))
        with pytest.raises(ProblemError, match=message) as e:
            load_networks(load_problem(path))
        assert str(path) in str(e.value)


def test_a_problem_missing_a_network_is_one_error():
    import dataclasses

    with pytest.raises(ProblemError, match="embedded: no generator"):
        load_networks(dataclasses.replace(embedded_problem(), generator=None))


def test_the_recall_settings_are_one_search_named_by_their_aliases(tmp_path):
    """``recall_tol`` and ``recall_max_splits`` are the fields of one `Search`, the recall stage's, over
    `RECALL_SEARCH` (the widest latent input, CROWN's slopes); the control bounds' search is another."""
    from verigan.recall import RECALL_SEARCH

    s = load_problem(write_problem(tmp_path, recall_tol=0.02, recall_max_splits=7)).settings
    assert s.recall_search == RECALL_SEARCH.replace(tol=0.02, max_splits=7)
    assert (s.recall_tol, s.recall_max_splits, s.tol, s.max_splits) == (0.02, 7, 0.01, 4)
    flat = s.flat()
    assert (flat["recall_tol"], flat["recall_max_splits"]) == (0.02, 7) and "recall_search" not in flat
    assert Settings().recall_search == RECALL_SEARCH.replace(tol=0.01, max_splits=60)
    # the recall store's key names tol and max_splits, as before, and the other fields only off their defaults
    default = Settings().recall_search
    assert s.recall_search.key_fields(default, always=("tol", "max_splits")) == {"tol": 0.02, "max_splits": 7}
    assert default.replace(batch_size=64).key_fields(default, always=("tol",)) == {"tol": 0.01, "batch_size": 64}
