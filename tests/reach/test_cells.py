"""Cells: the bounds-file reader (validation, one message per problem), closed and clamped overlaps."""

from __future__ import annotations

import numpy as np
import pytest

from verigan._errors import InputError, StoreError
from verigan.reach.cells import Grid, Partition, load_bounds

from ._tables import grid, write_bounds


def test_load_bounds_round_trip(tmp_path, rng):
    g = grid(p=(-11, 11, 4), theta=(-30, 30, 3))
    lo = rng.uniform(-5, 0, g.shape)
    hi = lo + rng.uniform(0, 3, g.shape)
    lo[1, 2] = hi[1, 2] = np.nan
    b = load_bounds(write_bounds(tmp_path / "b.npz", g, lo, hi))
    assert b.grid.shape == (4, 3)
    np.testing.assert_array_equal(b.grid.p_edges, g.p_edges)
    # flattened in C order [i_p, i_θ] -> i_p * n_θ + i_θ, matching the partition's cells
    k = 1 * 3 + 2
    assert b.table.unknown()[k] and b.table.unknown().sum() == 1
    np.testing.assert_array_equal(b.table.phi_min.reshape(g.shape), lo)
    part = b.table.partition
    np.testing.assert_array_equal(part.lower[k], [g.p_edges[1], g.theta_edges[2]])
    np.testing.assert_array_equal(part.upper[k], [g.p_edges[2], g.theta_edges[3]])
    assert float(b.settings["latent_bound"]) == 0.8


def test_load_bounds_without_optional_keys(tmp_path):
    g = grid(p=(-11, 11, 2), theta=(-30, 30, 2))
    path = write_bounds(tmp_path / "b.npz", g, -1.0, 1.0, gap_min=None, gap_max=None, converged=None)
    b = load_bounds(path)
    assert np.isnan(b.table.gap_min).all() and not b.table.converged.any()


@pytest.mark.parametrize(
    "extra, message",
    [
        (dict(phi_max=None), "missing key(s) phi_max"),
        (dict(p_edges=None, theta_edges=None), "missing key(s) p_edges, theta_edges"),
        (dict(phi_min=np.zeros((3, 2))), "phi_min has shape (3, 2), expected (2, 2)"),
        (dict(gap_min=np.zeros(4)), "gap_min has shape (4,)"),
        (dict(p_edges=np.array([-11.0, 1.0, 0.0])), "p_edges is not strictly increasing (edge 1"),
        (dict(theta_edges=np.array([-30.0, np.nan, 30.0])), "theta_edges contains NaN"),
        (dict(theta_edges=np.array([[-30.0, 0.0, 30.0]])), "theta_edges has shape (1, 3)"),
        (dict(phi_min=np.array([[0.0, 2.0], [0.0, 0.0]])), "phi_min > phi_max in cell [0, 1] (2.0 > 1.0)"),
        (dict(converged=np.ones((2, 2))), "converged has dtype float64, expected bool"),
        (dict(phi_min=np.array([["a", "b"], ["c", "d"]])), "phi_min has dtype <U1"),
    ],
)
def test_load_bounds_refuses(tmp_path, extra, message):
    g = grid(p=(-11, 11, 2), theta=(-30, 30, 2))
    path = write_bounds(tmp_path / "b.npz", g, -1.0, 1.0, **extra)
    with pytest.raises(StoreError) as e:
        load_bounds(path)
    assert str(path) in str(e.value) and message in str(e.value)


def test_load_bounds_missing_and_corrupt_files(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        load_bounds(tmp_path / "absent.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(StoreError, match="not a readable .npz"):
        load_bounds(bad)
    pickled = tmp_path / "obj.npz"
    np.savez(pickled, p_edges=np.array([object()], dtype=object))
    with pytest.raises(StoreError, match="p_edges is not a plain numeric array"):
        load_bounds(pickled)
    # a pickled settings entry is skipped, not fatal
    g = grid(p=(-11, 11, 2), theta=(-30, 30, 2))
    path = write_bounds(tmp_path / "b.npz", g, -1.0, 1.0, note=np.array([{"a": 1}], dtype=object))
    assert "note" not in load_bounds(path).settings


def test_load_bounds_refuses_npy_and_non_npy_members(tmp_path):
    import io
    import zipfile

    g = grid(p=(-11, 11, 2), theta=(-30, 30, 2))
    single = tmp_path / "single.npz"
    np.save(single.with_suffix(".npy"), np.zeros((2, 2)))
    single.with_suffix(".npy").rename(single)  # an .npy file under an .npz name
    with pytest.raises(StoreError, match="single.npz: a single .npy array, not an .npz bounds file"):
        load_bounds(single)
    good = write_bounds(tmp_path / "good.npz", g, -1.0, 1.0)
    member = tmp_path / "member.npz"
    with np.load(good) as data, zipfile.ZipFile(member, "w") as z:
        for key in data.files:
            buffer = io.BytesIO()
            np.save(buffer, data[key])
            z.writestr(f"{key}.npy", b"junk, not npy data" if key == "phi_max" else buffer.getvalue())
    with pytest.raises(StoreError, match="member.npz: phi_max is not a .npy array"):
        load_bounds(member)


def test_index_ranges_closed_and_clamped():
    g = Grid(np.array([0.0, 1.0, 2.0, 3.0]), np.array([-1.0, 0.0, 1.0]))
    boxes = np.array(
        [
            [[1.0, -0.5], [2.0, 0.5]],  # ends exactly on edges: touches both neighbours
            [[1.2, -0.5], [1.8, -0.1]],  # strictly inside cell 1 in p, cell 0 in θ
            [[-5.0, 3.0], [-4.0, 4.0]],  # entirely beyond the grid: clamped to the edge cells
            [[0.5, 1.0], [1.0, 1.0]],  # degenerate: θ exactly on the outer edge, p ends on an edge
            [[2.9999999999999996, 0.0], [7.0, 0.0]],
        ]
    )
    lo, hi = g.index_ranges(boxes[:, 0], boxes[:, 1])
    np.testing.assert_array_equal(lo, [[0, 0], [1, 0], [0, 1], [0, 1], [2, 0]])
    np.testing.assert_array_equal(hi, [[2, 1], [1, 0], [0, 1], [1, 1], [2, 1]])


def test_partition_off_runway():
    part = Partition.from_grid(Grid(np.array([-11.0, -10.0, 0.0, 10.0, 10.5]), np.array([0.0, 1.0])))
    np.testing.assert_array_equal(part.off_runway(), [True, False, False, True])
    np.testing.assert_allclose(part.areas(), [1.0, 10.0, 10.0, 0.5])
