"""Fuzz the NNet reader: a mutated file gives a valid `Network` or an `InputError` naming the file."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests._nets import random_network
from verigan import InputError
from verigan.networks import Network, load_nnet, save_nnet

_TINY = "// tiny\n1,1,1,1,\n1,1,\n0,\n-1.0,\n1.0,\n0.5,10.0,\n2.0,3.0,\n4.0,\n1.0,\n"
_GARBAGE = [
    "nan",
    "inf",
    "-inf",
    "1e400",
    "abc",
    ",",
    ",,",
    "\n",
    "//",
    "-",
    ".",
    "e",
    "0",
    "-1",
    "3",
    " ",
    "\t",
    "\x00",
    "1,2,3,",
    "\n\n",
    "999999999",
    "0x10",
    "1.5.2",
    "+",
    "é",
]


def _valid_text() -> str:
    import tempfile
    from pathlib import Path

    net = random_network(np.random.default_rng(7), [2, 3, 2])
    net = Network(net.weights, net.biases, [0.5, -0.5], [2.0, 4.0], 1.0, 3.0, domain=([-1, -2], [1, 2]))
    with tempfile.TemporaryDirectory() as d:
        save_nnet(net, Path(d) / "n.nnet")
        return (Path(d) / "n.nnet").read_text()


_SEEDS = [_TINY, _valid_text()]

_mutation = st.one_of(
    st.tuples(st.just("delete"), st.floats(0, 1), st.integers(1, 12)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.sampled_from(_GARBAGE)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.text(max_size=6)),
    st.tuples(st.just("replace_token"), st.floats(0, 1), st.sampled_from(_GARBAGE)),
    st.tuples(st.just("drop_line"), st.floats(0, 1), st.just(None)),
    st.tuples(st.just("duplicate_line"), st.floats(0, 1), st.just(None)),
)


def _mutate(text: str, mutations) -> str:
    for kind, where, arg in mutations:
        if kind in ("drop_line", "duplicate_line"):
            lines = text.split("\n")
            k = min(int(where * len(lines)), len(lines) - 1)
            lines[k : k + 1] = [] if kind == "drop_line" else [lines[k], lines[k]]
            text = "\n".join(lines)
            continue
        if kind == "replace_token":
            tokens = text.split(",")
            k = min(int(where * len(tokens)), len(tokens) - 1)
            tokens[k] = arg
            text = ",".join(tokens)
            continue
        i = min(int(where * len(text)), len(text))
        text = text[:i] + text[i + arg :] if kind == "delete" else text[:i] + arg + text[i:]
    return text


@settings(
    max_examples=200,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    seed=st.sampled_from(range(len(_SEEDS))),
    mutations=st.lists(_mutation, min_size=1, max_size=5),
    normalization=st.sampled_from(["apply", "ignore"]),
)
def test_mutated_nnet_files_load_or_raise_input_error(tmp_path, seed, mutations, normalization):
    path = tmp_path / "fuzz.nnet"
    path.write_text(_mutate(_SEEDS[seed], mutations), encoding="utf-8")
    try:
        net = load_nnet(path, normalization=normalization)
    except InputError as e:
        assert "fuzz.nnet" in str(e)
        return
    assert isinstance(net, Network)
    assert all(np.isfinite(w).all() for w in net.weights + net.biases)
    y = net.evaluate(np.zeros((1, net.n_inputs)))
    assert y.shape == (1, net.n_outputs)
