"""trajectory.npz as records.write_trajectory writes it: an npz that numpy reads, every array back bit for bit."""

from __future__ import annotations

import os
import zipfile

import numpy as np
import pytest
import torch

from aac_torch.outputs import records


def test_a_trajectory_reads_back_bit_for_bit_as_numpy_s_own_npz(tmp_path):
    rng = np.random.default_rng(0)
    samples = {"x": torch.from_numpy(rng.normal(size=(3, 11, 2))), "t": np.linspace(0.0, 1.0, 11),
               "value": np.array([[np.nan, np.inf, -0.0]]), "valid": rng.random((3, 11)) > 0.5,
               "u32": rng.normal(size=(4,)).astype(np.float32), "steps": np.arange(5), "scalar": np.float64(2.5)}
    path = tmp_path / "trajectory.npz"
    records.write_trajectory(path, samples)
    expected = {key: value.numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
                for key, value in samples.items()}
    with np.load(path) as loaded:
        assert sorted(loaded.files) == sorted(expected)
        for key, value in expected.items():
            assert loaded[key].dtype == value.dtype and loaded[key].shape == value.shape, key
            assert loaded[key].tobytes() == value.tobytes(), key
    assert records.read_trajectory(path, ["t"]).keys() == {"t"}
    with zipfile.ZipFile(path) as archive:  # one .npy member per array, as np.savez_compressed
        assert sorted(info.filename for info in archive.infolist()) == sorted(f"{key}.npy" for key in expected)
    assert not list(tmp_path.glob("*.tmp*"))


@pytest.mark.parametrize("compression", [True, False, "auto"])
def test_each_compression_deflates_what_it_says_and_reads_back_bit_for_bit(tmp_path, compression):
    """auto deflates an array where zlib's fastest level at least halves it (a mask, a constant, a repeated probe),
    not noise-like floats; true deflates all, false none."""
    rng = np.random.default_rng(1)
    noise = rng.normal(size=(64, 3000, 3))  # 4.6 MB: judged on pieces, not whole
    arrays = {"noise": noise, "constant": np.full((64, 3000, 2), 1.5), "valid": np.ones((64, 3000), dtype=bool),
              "periodic": np.tile(rng.normal(size=(1, 100, 2)), (64, 30, 1)), "t": np.linspace(0.0, 30.0, 3000),
              "empty": np.zeros((0, 3)), "scalar": np.float64(2.5)}
    path = tmp_path / "trajectory.npz"
    records.write_trajectory(path, arrays, compression)
    with zipfile.ZipFile(path) as archive:
        deflated = {info.filename[:-4] for info in archive.infolist() if info.compress_type == zipfile.ZIP_DEFLATED}
        stored = {info.compress_type for info in archive.infolist()} - {zipfile.ZIP_DEFLATED}
    assert stored <= {zipfile.ZIP_STORED}
    expected = {True: set(arrays), False: set(), "auto": {"constant", "valid", "periodic"}}[compression]
    assert deflated == expected
    with np.load(path) as loaded:
        for key, value in arrays.items():
            assert loaded[key].dtype == value.dtype and loaded[key].tobytes() == np.asarray(value).tobytes(), key


def test_deflates_judges_a_large_array_on_pieces_of_it():
    """Four pieces, from the start to the end of a 40 MB array, judge it: zeros but for noise over its first three
    quarters (three of the pieces) do not halve; noise over its first quarter (one piece) does."""
    data = np.zeros(5_000_000)
    assert records.deflates(data)
    noise = np.random.default_rng(2).normal(size=len(data))
    data[: len(data) // 4] = noise[: len(data) // 4]
    assert records.deflates(data)
    data[: 3 * len(data) // 4] = noise[: 3 * len(data) // 4]
    assert not records.deflates(data)
    assert not records.deflates(np.random.default_rng(3).normal(size=100))


def test_a_compression_that_is_none_of_three_is_refused(tmp_path):
    with pytest.raises(ValueError, match="compression: expected true, false or auto"):
        records.write_trajectory(tmp_path / "trajectory.npz", {"t": np.zeros(3)}, "yes")
    assert not list(tmp_path.iterdir())


def test_two_processes_writing_one_file_at_once_each_write_it_whole(tmp_path):
    """Two aac-summarize of one sweep at once: the temporary name was shared, and one renamed the other's file
    from under it (FileNotFoundError)."""
    path = tmp_path / "figure.png"

    def slow(temporary):  # another process writes the same file while this one is halfway through it
        temporary.write_bytes(b"this process's ")
        pid = os.fork()
        if pid == 0:
            try:
                records.write_whole(path, lambda other: other.write_bytes(b"the other's"))
            finally:
                os._exit(0)
        os.waitpid(pid, 0)
        with open(temporary, "ab") as file:
            file.write(b"figure")

    records.write_whole(path, slow)
    assert path.read_bytes() == b"this process's figure"
    assert [entry.name for entry in tmp_path.iterdir()] == ["figure.png"]
