"""Dataset readers and writers: HDF5 round trips in both orientations, X-Plane folders, state CSVs, errors."""

from __future__ import annotations

import h5py
import numpy as np
import pytest
from PIL import Image

from verigan._errors import InputError
from verigan.observations import datasets
from verigan.observations import preprocess as pp


def _data(rng, n=5):
    states = datasets.sample_states(n, rng)
    images = rng.random((n, 8, 16)).astype(np.float32)
    return states, images


def test_sample_states_paper_ranges_and_determinism():
    states = datasets.sample_states(2000, 0)
    assert states.shape == (2000, 3)
    for k, (lo, hi) in enumerate([(-11, 11), (-30, 30), (322, 522)]):
        assert lo <= states[:, k].min() and states[:, k].max() <= hi
        assert states[:, k].max() - states[:, k].min() > 0.95 * (hi - lo)
    np.testing.assert_array_equal(states, datasets.sample_states(2000, 0))
    custom = datasets.sample_states(50, 1, downtrack=(100.0, 110.0))
    assert custom[:, 2].min() >= 100 and custom[:, 2].max() <= 110
    with pytest.raises(InputError, match="downtrack range"):
        datasets.sample_states(5, 0, downtrack=(10.0, 0.0))


def test_h5_round_trip(tmp_path, rng):
    states, images = _data(rng)
    datasets.write_h5(tmp_path / "d.h5", states, images)
    s, i = datasets.read_h5(tmp_path / "d.h5")
    np.testing.assert_array_equal(s, states)
    np.testing.assert_array_equal(i, images)
    assert i.dtype == np.float32 and s.dtype == np.float64


def test_h5_julia_orientation(tmp_path, rng):
    states, images = _data(rng, n=4)
    with h5py.File(tmp_path / "j.h5", "w") as f:  # as a Julia (N, 3) / (N, 8, 16) array reads in h5py
        f["X_train"] = states.T
        f["y_train"] = images.transpose(2, 1, 0)
    s, i = datasets.read_h5(tmp_path / "j.h5")
    np.testing.assert_array_equal(s, states)
    np.testing.assert_array_equal(i, images)


def test_h5_sixteen_images_are_not_ambiguous(tmp_path, rng):
    states, images = _data(rng, n=16)  # y_train (16, 8, 16) fits both orientations; X_train decides
    with h5py.File(tmp_path / "j.h5", "w") as f:
        f["X_train"] = states.T
        f["y_train"] = images.transpose(2, 1, 0)
    np.testing.assert_array_equal(datasets.read_h5(tmp_path / "j.h5")[1], images)
    datasets.write_h5(tmp_path / "n.h5", states, images)
    np.testing.assert_array_equal(datasets.read_h5(tmp_path / "n.h5")[1], images)


def _write(path, **arrays):
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f[k] = v


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"X_train": np.zeros((4, 3))}, "no dataset 'y_train'"),
        ({"X_train": np.zeros((4, 5)), "y_train": np.zeros((4, 8, 16))}, r"X_train has shape \(4, 5\)"),
        ({"X_train": np.zeros((4, 3)), "y_train": np.zeros((4, 16, 8))}, r"y_train has shape \(4, 16, 8\)"),
        ({"X_train": np.zeros((4, 3)), "y_train": np.zeros((5, 8, 16))}, "4 states but y_train 5 images"),
        ({"X_train": np.zeros((3, 3)), "y_train": np.zeros((16, 8, 16))}, "orientation is ambiguous"),
        ({"X_train": np.full((2, 3), np.nan), "y_train": np.zeros((2, 8, 16))}, "'X_train' contains NaN"),
        ({"X_train": np.zeros((3, 2)), "y_train": np.zeros((2, 8, 16))}, "different orientations"),
    ],
)
def test_h5_errors(tmp_path, arrays, message):
    path = tmp_path / "bad.h5"
    _write(path, **arrays)
    with pytest.raises(InputError, match=message) as e:
        datasets.read_h5(path)
    assert "bad.h5" in str(e.value)


def test_h5_three_states_take_the_orientation_of_the_images(tmp_path, rng):
    states, images = _data(rng, n=3)  # X_train 3×3 fits both; y_train decides
    _write(tmp_path / "j.h5", X_train=states.T, y_train=images.transpose(2, 1, 0))
    np.testing.assert_array_equal(datasets.read_h5(tmp_path / "j.h5")[0], states)
    _write(tmp_path / "n.h5", X_train=states, y_train=images)
    np.testing.assert_array_equal(datasets.read_h5(tmp_path / "n.h5")[0], states)


def test_h5_missing_and_not_hdf5(tmp_path):
    with pytest.raises(InputError, match="nope.h5: no such file"):
        datasets.read_h5(tmp_path / "nope.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(InputError, match="text.h5: not an HDF5 file"):
        datasets.read_h5(tmp_path / "text.h5")


def test_write_h5_checks_shapes(tmp_path):
    with pytest.raises(InputError, match=r"images have shape \(2, 8, 8\)"):
        datasets.write_h5(tmp_path / "x.h5", np.zeros((2, 3)), np.zeros((2, 8, 8)))


LABELS = "image_filename,distance_to_centerline_meters,downtrack_position_meters,heading_error_degrees\n"


def test_xplane_folder_all_sizes(tmp_path, rng):
    small = rng.integers(0, 256, (240, 430, 3), dtype=np.uint8)
    large = rng.integers(0, 256, (960, 1720, 3), dtype=np.uint8)
    capture = rng.integers(0, 256, (200, 360), dtype=np.uint8)
    Image.fromarray(small).save(tmp_path / "a.png")
    Image.fromarray(large).save(tmp_path / "b.png")
    Image.fromarray(capture).save(tmp_path / "c.png")
    (tmp_path / "labels.csv").write_text(LABELS + "a.png,1.5,60,-3\nb.png,-2,70,4\nc.png,0,80,10\n")
    images, states = datasets.read_xplane_folder(tmp_path)
    np.testing.assert_array_equal(states, [[1.5, -3, 60], [-2, 4, 70], [0, 10, 80]])
    assert images.shape == (3, 8, 16) and images.dtype == np.float32
    np.testing.assert_array_equal(images[0], pp.from_screenshot(small))
    np.testing.assert_array_equal(images[1], pp.from_screenshot(large))
    np.testing.assert_array_equal(images[2], pp.from_capture(capture))  # a capture skips the row cut


@pytest.mark.parametrize(
    "labels, files, message",
    [
        (None, {}, "no labels.csv"),
        ("image_filename,p\nx.png,1\n", {}, "missing column.*distance_to_centerline_meters"),
        (LABELS + "x.png,1,2,3\n", {}, "line 2: image x.png not found"),
        (LABELS + "x.png,one,2,3\n", {"x.png": (240, 430)}, "line 2: column distance_to_centerline_meters"),
        (LABELS + "x.png,1,2,3\n", {"x.png": (100, 100)}, "size 100×100"),
        (LABELS, {}, "no images listed"),
    ],
)
def test_xplane_folder_errors(tmp_path, labels, files, message):
    if labels is not None:
        (tmp_path / "labels.csv").write_text(labels)
    for name, (h, w) in files.items():
        Image.fromarray(np.zeros((h, w, 3), dtype=np.uint8)).save(tmp_path / name)
    with pytest.raises(InputError, match=message):
        datasets.read_xplane_folder(tmp_path)


def test_xplane_folder_not_an_image(tmp_path):
    (tmp_path / "labels.csv").write_text(LABELS + "x.png,1,2,3\n")
    (tmp_path / "x.png").write_text("not a png")
    with pytest.raises(InputError, match="x.png: not a readable image"):
        datasets.read_xplane_folder(tmp_path)


def test_states_csv(tmp_path):
    (tmp_path / "s.csv").write_text("theta,p,downtrack,extra\n1,2,300,x\n-4,5.5,310,y\n")
    np.testing.assert_array_equal(datasets.read_states_csv(tmp_path / "s.csv"), [[2, 1, 300], [5.5, -4, 310]])
    (tmp_path / "bad.csv").write_text("p,theta\n1,2\n")
    with pytest.raises(InputError, match="bad.csv: missing column.*downtrack"):
        datasets.read_states_csv(tmp_path / "bad.csv")
    (tmp_path / "nan.csv").write_text("p,theta,downtrack\n1,nan,3\n")
    with pytest.raises(InputError, match="nan.csv, line 2: column theta is NaN"):
        datasets.read_states_csv(tmp_path / "nan.csv")
