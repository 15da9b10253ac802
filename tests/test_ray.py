"""`--ray` for real: `verigan run` and `verigan bounds` on a Ray cluster give the results of one process, and a
worker killed in the middle of a chunk is retried without loss (verigan._parallel.on_ray).

One cluster for the module (Ray takes many seconds to start): two CPUs, no dashboard, nothing from the
network. The tests skip where Ray is not installed (``pip install 'verigan[ray]'``).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests._cli import bounds_args, one_line_error
from tests._nets import random_network
from tests.pipeline._fixtures import write_problem
from verigan.cli.main import main
from verigan.networks import save_nnet

FIELDS = ("phi_min", "phi_max", "gap_min", "gap_max", "converged", "n_splits_min", "n_splits_max")


@pytest.fixture(scope="module")
def cluster():
    """The address of a Ray cluster started here (this process is its first driver)."""
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'verigan[ray]')")
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"  # no usage report over the network
    context = ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=100 * 1024**2)
    yield context.address_info["address"]
    ray.shutdown()


@pytest.fixture(scope="module")
def problem(tmp_path_factory):
    """A tiny taxi problem (4 × 4 cells in 4 chunks) and its result in one process."""
    folder = tmp_path_factory.mktemp("ray")
    config = write_problem(folder / "p", grid=(4, 4), max_splits=1000, tol=1e-9, chunk_size=4)
    assert main(["run", str(config), "--out", str(folder / "one")]) == 0
    return config, folder


def _arrays(path: Path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _verigan(*argv) -> subprocess.Popen:
    """`verigan argv` in another process: another driver of the cluster, as on a user's machine."""
    code = "import sys\nfrom verigan.cli.main import main\nsys.exit(main(sys.argv[1:]))"
    return subprocess.Popen(
        [sys.executable, "-c", code, *map(str, argv)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def test_run_on_ray_equals_one_process(cluster, problem, tmp_path):
    config, folder = problem
    assert main(["run", str(config), "--out", str(tmp_path / "ray"), "--ray", cluster]) == 0
    _same(_arrays(folder / "one" / "bounds.npz"), _arrays(tmp_path / "ray" / "bounds.npz"))


@pytest.mark.parametrize("where", ["address", "local"])
def test_bounds_on_ray_from_another_process_equals_one_process(cluster, tmp_path, rng, where):
    """`verigan bounds --ray` joining the test's cluster by its address, and with `--ray local` starting a
    cluster of its own."""
    net = tmp_path / "full.nnet"
    save_nnet(random_network(rng, [4, 10, 10, 2]), net)
    one, on_ray = tmp_path / "one.npz", tmp_path / "ray.npz"
    assert main(bounds_args(net, one, (4, 3), "--max-splits", "40", "--chunk", "3")) == 0
    address = cluster if where == "address" else "local"
    driver = _verigan(*bounds_args(net, on_ray, (4, 3), "--max-splits", "40", "--chunk", "3", "--ray", address))
    _, err = driver.communicate(timeout=300)
    assert driver.returncode == 0, err
    _same(_arrays(one), _arrays(on_ray))


def _chunk_workers() -> list[int]:
    """Ray workers now running a verigan job (Ray names a busy worker's process ``ray::<function>``)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes()
            except OSError:
                continue
            if cmdline.startswith(b"ray::_ray_job"):
                pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="finding Ray's workers needs /proc")
def test_a_worker_killed_mid_chunk_is_retried_without_loss(cluster, problem, tmp_path):
    """SIGKILL the first worker seen running a chunk; the run still finishes every chunk, with the results of
    one process."""
    config, folder = problem
    killed = []

    def kill_one():
        deadline = time.monotonic() + 240
        while not killed and time.monotonic() < deadline:
            for pid in _chunk_workers():
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                break
            time.sleep(0.02)

    driver = _verigan("run", config, "--out", tmp_path / "ray", "--ray", cluster)
    killer = threading.Thread(target=kill_one)
    killer.start()
    _, err = driver.communicate(timeout=300)
    killer.join()
    assert killed, "no Ray worker was seen running a chunk"
    assert driver.returncode == 0, err
    _same(_arrays(folder / "one" / "bounds.npz"), _arrays(tmp_path / "ray" / "bounds.npz"))
    stored = sorted(p.name for p in (tmp_path / "ray" / "store").rglob("chunk-*.npz"))
    assert len(stored) == 4, stored


def test_errors_on_the_cluster_come_back_as_themselves_or_as_one_line(cluster, monkeypatch):
    """An error in a job is raised as itself; a job whose worker dies on every try ends in one line."""
    from verigan import VeriganError
    from verigan._parallel import on_ray

    with pytest.raises(ValueError, match="invalid literal"):
        list(on_ray(int, ["not a number"], cluster))
    monkeypatch.setattr("verigan._parallel.RAY_RETRIES", 0)
    with pytest.raises(VeriganError, match=r"job 0 failed 1 times on the cluster") as e:
        list(on_ray(os._exit, [1], cluster))  # the worker process ends in the middle of its job
    assert "rerun to resume" in e.value.hint


def test_bad_addresses_are_one_line_errors(cluster, tmp_path, rng, capsys):
    net = tmp_path / "full.nnet"
    save_nnet(random_network(rng, [4, 6, 2]), net)
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = bounds_args(net, tmp_path / "b.npz", (2, 2), "--max-splits", "5", "--ray")
    one_line_error(capsys, [*args, f"127.0.0.1:{port}"], f"--ray 127.0.0.1:{port}: no Ray cluster answers there")
    one_line_error(capsys, [*args, "somewhere"], "--ray somewhere: expected local, auto, HOST:PORT")
    one_line_error(capsys, ["run", "--ray", "ray://nowhere"], "--ray ray://nowhere: expected local, auto, HOST:PORT")
