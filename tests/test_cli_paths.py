"""Output paths: refused before any work when they would overwrite an input or cannot be written."""

from __future__ import annotations

import numpy as np
import pytest

from shprobe import cli
from shprobe.errors import ShprobeFileError, VolumeFormatError
from shprobe.volume import ProbeVolume


@pytest.fixture
def inputs(tmp_path):
    np.save(tmp_path / "p.npy", np.array([[0.2, 0.2, 0.2]]))
    np.save(tmp_path / "n.npy", np.array([[0.0, 1.0, 0.0]]))
    (tmp_path / "a_file").write_text("not a folder")
    (tmp_path / "folder").mkdir()
    return tmp_path


def run(capsys, *argv):
    rc = cli.main(list(argv))
    err = capsys.readouterr().err
    return rc, err


@pytest.mark.parametrize(
    "output, fragment",
    [("p.npy", "is also the input --points"), ("folder", "is a directory"), ("a_file/E.npz", "is not a directory")],
)
def test_reference_output_checked_first(inputs, capsys, output, fragment):
    d = inputs
    before = (d / "p.npy").read_bytes()
    rc, err = run(capsys, "reference", "cornell_box", "--points", str(d / "p.npy"), "--normals", str(d / "n.npy"),
                  "--spp", "4", "-o", str(d / output))
    assert rc == 2 and fragment in err and len(err.strip().splitlines()) == 1
    assert (d / "p.npy").read_bytes() == before  # the input is untouched


def test_two_outputs_of_one_run_must_differ(inputs, capsys):
    out = str(inputs / "im.exr")
    rc, err = run(capsys, "render", "cornell_box", "--reference", "--spp", "1", "--camera", "0.27", "0.27", "-0.8",
                  "0.27", "0.27", "0.3", "40", "--size", "4", "4", "-o", out, "--png", out)
    assert rc == 2 and "is also the output -o" in err
    assert not (inputs / "im.exr").exists()


def test_npy_and_folder_are_not_volumes(inputs):
    with pytest.raises(VolumeFormatError, match="not a readable .npz file"):
        ProbeVolume.load(inputs / "p.npy")
    with pytest.raises(VolumeFormatError, match="is a directory"):
        ProbeVolume.load(inputs / "folder")


def test_atomic_write_errors_name_the_file(inputs):
    from shprobe._io import atomic_path

    with pytest.raises(ShprobeFileError, match="is a directory"):
        with atomic_path(inputs / "folder"):
            pass
    with pytest.raises(ShprobeFileError, match="cannot write"):
        with atomic_path(inputs / "a_file" / "x.npz"):
            pass


@pytest.mark.parametrize("exposure", [float("nan"), 1e6])
def test_tonemap_rejects_unusable_exposure(exposure):
    from shprobe.errors import InvalidArgumentError
    from shprobe.imageio import tonemap

    with pytest.raises(InvalidArgumentError, match="exposure"):
        tonemap(np.ones((2, 2, 3)), exposure=exposure)


def test_impossible_sizes_are_one_line(tmp_path, capsys):
    rc, err = run(capsys, "bake", "cornell_box", "--resolution", "100000", "100000", "100000", "--no-progress",
                  "-o", str(tmp_path / "v.npz"))
    assert rc == 2 and "more than this machine's" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "v.npz.partial").exists()  # refused before the checkpoint is opened


def test_missing_cuda_device_is_one_line_on_stderr(tmp_path):
    """Without a CUDA driver, ``--device cuda`` is refused before Warp prints its own native errors."""
    import subprocess
    import sys

    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("a CUDA device is present")
    out = tmp_path / "v.npz"
    proc = subprocess.run([sys.executable, "-m", "shprobe", "bake", "cornell_box", "--device", "cuda", "-o", str(out)],
                          capture_output=True, text=True, timeout=120)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1, proc.stderr
    assert lines[0].startswith("shprobe bake: error: device 'cuda'") and not out.exists()
