"""trajectory.npz as records.write_trajectory writes it: an npz that numpy reads, every array back bit for bit."""

from __future__ import annotations

import os
import zipfile

import numpy as np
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
    with zipfile.ZipFile(path) as archive:  # compressed, one .npy member per array, as np.savez_compressed
        assert sorted(info.filename for info in archive.infolist()) == sorted(f"{key}.npy" for key in expected)
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_DEFLATED}
    assert not list(tmp_path.glob("*.tmp*"))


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
