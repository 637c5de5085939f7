"""Bad inputs and a hostile environment: full disks, unwritable folders, closed pipes, kills,
tiny or absurd environment maps, truncated EXRs and volumes of another scene. Each is one
line on stderr and a non-zero exit from the CLI (one ShprobeError from the API), and nothing
half-written is left behind."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
import textwrap
import types
import warnings

import numpy as np
import pytest

from shprobe import cli, scenes
from shprobe.errors import ImageError, InvalidArgumentError, SceneError, ShprobeFileError
from shprobe.imageio import MAX_TEXEL, read_exr, write_exr

from _query_volumes import random_volume

CAMERA = ["--camera", "0.278", "0.273", "-0.8", "0.278", "0.273", "0.28", "39.3", "--size", "8", "6"]


def run(capsys, *argv):
    rc = cli.main(list(argv))
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def one_line(err: str) -> str:
    """The one line of ``err``, besides the note a cold Warp kernel cache adds before the work starts."""
    from shprobe.commands._progress import COMPILE_MESSAGE

    lines = [line for line in err.strip().splitlines() if line != COMPILE_MESSAGE]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def leftovers(folder) -> list[str]:
    """Files of ``folder`` that an atomic write leaves while it runs (``.NAME.XXXX``)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


@pytest.fixture
def inputs(tmp_path):
    np.save(tmp_path / "p.npy", np.array([[0.2, 0.2, 0.2], [0.3, 0.1, 0.25]]))
    np.save(tmp_path / "n.npy", np.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]]))
    vol = random_volume(np.random.default_rng(7), resolution=(3, 3, 3), spacing=0.2, origin=(0.08, 0.08, 0.08),
                        invalid_fraction=0.0)
    vol.save(tmp_path / "vol.npz")
    return tmp_path


def _enospc(*args, **kwargs):
    f = args[0] if args and hasattr(args[0], "write") else None
    if f is not None:
        f.write(b"partial")  # the disk filled up part of the way through
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


# --------------------------------------------------------------------------- full disk


def test_atomic_path_turns_write_errors_into_one_error(tmp_path):
    from shprobe._io import atomic_path

    target = tmp_path / "out.npz"
    target.write_bytes(b"the previous result")
    for code in (errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EIO):
        with pytest.raises(ShprobeFileError, match=os.strerror(code)) as info:
            with atomic_path(target) as tmp:
                tmp.write_bytes(b"half")
                raise OSError(code, os.strerror(code))
        assert info.value.path == str(target)
        assert target.read_bytes() == b"the previous result" and leftovers(tmp_path) == []


def test_atomic_path_refused_folder_is_one_error(tmp_path, monkeypatch):
    import tempfile

    from shprobe._io import atomic_path

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(ShprobeFileError, match="cannot write here .Read-only file system"):
        with atomic_path(tmp_path / "x.npy"):
            pass


@pytest.mark.parametrize("command", ["bake", "query", "reference", "render", "render-png"])
def test_full_disk_is_one_line(inputs, capsys, monkeypatch, command):
    d = inputs
    if command == "bake":
        monkeypatch.setattr(np, "savez", _enospc)
        monkeypatch.setattr(np, "savez_compressed", _enospc)
        argv = ["bake", "cornell_box", "--resolution", "2", "2", "2", "--rays", "8", "--no-progress",
                "-o", str(d / "out.npz")]
    elif command == "query":
        monkeypatch.setattr(np, "save", _enospc)
        argv = ["query", str(d / "vol.npz"), "--points", str(d / "p.npy"), "--normals", str(d / "n.npy"),
                "-o", str(d / "out.npy")]
    elif command == "reference":
        monkeypatch.setattr(np, "savez", _enospc)
        argv = ["reference", "cornell_box", "--points", str(d / "p.npy"), "--normals", str(d / "n.npy"),
                "--spp", "2", "--no-progress", "-o", str(d / "out.npz")]
    elif command == "render":
        # the OpenEXR bindings report a full disk as a RuntimeError naming the file they write
        class File:
            def __init__(self, header, channels):
                pass

            def __enter__(self):
                return self

            def __exit__(self, *exc):
                return False

            def write(self, path):
                open(path, "wb").write(b"partial")
                raise RuntimeError(f'Failed to write pixel data to image file "{path}". No space left on device.')

        fake = types.SimpleNamespace(File=File, ZIP_COMPRESSION=3, scanlineimage=0)
        monkeypatch.setitem(sys.modules, "OpenEXR", fake)
        argv = ["render", "cornell_box", str(d / "vol.npz"), "--mode", "irradiance", *CAMERA, "-o", str(d / "out.exr")]
    else:
        from PIL import Image

        def full(self, fp, *args, **kwargs):
            open(fp, "wb").write(b"partial")
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        monkeypatch.setattr(Image.Image, "save", full)
        argv = ["render", "cornell_box", str(d / "vol.npz"), "--mode", "irradiance", *CAMERA, "-o", str(d / "out.exr"),
                "--png", str(d / "out.png")]
    rc, _, err = run(capsys, *argv)
    line = one_line(err)
    assert rc == 2 and line.startswith(f"shprobe {argv[0]}: error: ") and "No space left on device" in line
    assert not (d / "out.npz").exists() and not (d / "out.npy").exists() and not (d / "out.png").exists()
    assert leftovers(d) == []
    if command == "bake":
        assert leftovers(d / "out.npz.partial") == []  # the checkpoint's bricks are written atomically too


def test_unwritable_system_folder_is_one_line(tmp_path, capsys):
    """``-o /proc/v.npz``: the bake's checkpoint folder cannot be made there."""
    if not os.path.isdir("/proc"):
        pytest.skip("no /proc here")
    rc, _, err = run(capsys, "bake", "cornell_box", "--resolution", "2", "2", "2", "--rays", "8", "--no-progress",
                     "-o", "/proc/v.npz")
    line = one_line(err)
    assert rc == 2 and line.startswith("shprobe bake: error: ") and "/proc/v.npz" in line


def test_os_error_with_a_file_name_is_one_line(capsys, monkeypatch):
    """Any OSError a command meets (here a folder that cannot be made) names its file in one line."""
    from shprobe.commands import scene as scene_command

    def refuse(args):
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), "/somewhere/out.npz.partial")

    monkeypatch.setattr(scene_command, "_list", refuse)
    rc, _, err = run(capsys, "scene", "list")
    assert rc == 2 and one_line(err) == "shprobe scene: error: /somewhere/out.npz.partial: Permission denied"


# --------------------------------------------------------------------------- pipes and kills


def test_closed_stdout_ends_quietly(tmp_path):
    """``shprobe ... | head``: the reader goes away; no BrokenPipeError traceback."""
    proc = subprocess.Popen([sys.executable, "-m", "shprobe", "scene", "info", "cornell_box"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, cwd=tmp_path)
    proc.stdout.close()  # before the command has written anything
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=120)
    assert rc == cli.EXIT_BROKEN_PIPE and err == ""


_KILL_DURING_SAVE = textwrap.dedent("""
    import os, signal, sys, time
    import numpy as np
    from shprobe import cli

    def killed_while_saving(f, **arrays):
        f.write(b"half of an npz")
        f.flush()
        os.kill(os.getpid(), signal.{signal})
        time.sleep(60)  # the signal arrives here

    np.savez = killed_while_saving
    sys.exit(cli.main(sys.argv[1:]))
""")


@pytest.mark.parametrize("sig, rc, word", [("SIGTERM", 143, "terminated"), ("SIGINT", 130, "interrupted")])
def test_kill_during_the_final_save_leaves_nothing(inputs, sig, rc, word):
    d = inputs
    out = d / "ref.npz"
    proc = subprocess.run([sys.executable, "-c", _KILL_DURING_SAVE.format(signal=sig), "reference", "cornell_box",
                           "--points", str(d / "p.npy"), "--normals", str(d / "n.npy"), "--spp", "2", "--no-progress",
                           "-o", str(out)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == rc and one_line(proc.stderr) == f"shprobe reference: {word}"
    assert not out.exists() and leftovers(d) == []


def test_keyboard_interrupt_during_a_save_removes_the_temporary_file(inputs, capsys, monkeypatch):
    def interrupted(f, *args, **kwargs):
        f.write(b"partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "save", interrupted)
    d = inputs
    rc, _, err = run(capsys, "query", str(d / "vol.npz"), "--points", str(d / "p.npy"), "--normals", str(d / "n.npy"),
                     "-o", str(d / "e.npy"))
    assert rc == 130 and one_line(err) == "shprobe query: interrupted"
    assert not (d / "e.npy").exists() and leftovers(d) == []


# --------------------------------------------------------------------------- environment maps


def _texel_integrals_l01(image: np.ndarray) -> np.ndarray:
    """Float64 closed-form ``integral L Y_lm`` for l = 0, 1 of a lat-long map of constant texels ``[4, C]``.

    Over a texel ``theta in [t0, t1], phi in [p0, p1]`` (``theta = pi v``, ``phi = 2 pi (u - 0.5)``,
    direction ``(sin t sin p, cos t, -sin t cos p)``, ``dOmega = sin t dt dp``).
    """
    h, w, c = image.shape
    t = np.pi * np.arange(h + 1) / h
    p = 2.0 * np.pi * (np.arange(w + 1) / w - 0.5)
    t0, t1, p0, p1 = t[:-1, None], t[1:, None], p[None, :-1], p[None, 1:]
    one = (np.cos(t0) - np.cos(t1)) * (p1 - p0)  # integral of 1
    y = 0.5 * (np.sin(t1) ** 2 - np.sin(t0) ** 2) * (p1 - p0)  # integral of cos t sin t
    sin2 = 0.5 * (t1 - t0) - 0.25 * (np.sin(2 * t1) - np.sin(2 * t0))  # integral of sin^2 t
    x = sin2 * (np.cos(p0) - np.cos(p1))
    z = -sin2 * (np.sin(p1) - np.sin(p0))
    c0, c1 = 0.5 / np.sqrt(np.pi), np.sqrt(3.0 / (4.0 * np.pi))
    basis = [c0 * one, c1 * y, c1 * z, c1 * x]  # index l*(l+1)+m: Y00, Y1-1 (y), Y10 (z), Y11 (x)
    return np.array([[float((b * image[..., k]).sum()) for k in range(c)] for b in basis])


@pytest.mark.parametrize("shape", [(1, 1), (1, 2), (2, 4), (3, 5), (8, 16)])
def test_small_environment_maps_are_projected_correctly(tmp_path, capsys, shape):
    """A 1 x 1 map is a constant sky: ``L_1m = 0``, not the -12.3 a texel-centre sum gives."""
    import json

    rng = np.random.default_rng(shape[0] * 10 + shape[1])
    if shape == (1, 1):
        image = np.full((1, 1, 3), 2.0, np.float32)
    else:
        image = rng.uniform(0.2, 3.0, (*shape, 3)).astype(np.float32)
    path = write_exr(tmp_path / "tiny.exr", image)
    rc, out, _ = run(capsys, "sh", str(path), "--order", "2", "--json")
    assert rc == 0
    coeffs = np.array([c["value"] for c in json.loads(out)["coefficients"]])
    exact = _texel_integrals_l01(image.astype(np.float64))
    np.testing.assert_allclose(coeffs[:4], exact, rtol=0, atol=1e-3 * exact[0].max())
    if shape == (1, 1):
        np.testing.assert_allclose(coeffs[4:], 0.0, atol=1e-3 * exact[0].max())  # constant: band 2 vanishes too


def test_projection_image_keeps_the_light_and_large_maps(rng):
    from shprobe import sh
    from shprobe.envmap import MIN_PROJECTION_HEIGHT, MIN_PROJECTION_WIDTH, projection_image

    tiny = rng.uniform(0.0, 1.0, (2, 4, 3)).astype(np.float32)
    fine = projection_image(tiny)
    assert fine.shape[0] >= MIN_PROJECTION_HEIGHT and fine.shape[1] >= MIN_PROJECTION_WIDTH
    ky, kx = fine.shape[0] // 2, fine.shape[1] // 4
    np.testing.assert_array_equal(fine[::ky, ::kx], tiny)  # each texel repeated, nothing else
    exact = _texel_integrals_l01(tiny.astype(np.float64))
    plain = sh.project_latlong(tiny, 1)
    assert np.abs(plain - exact).max() > 0.1 * exact[0].max()  # the point rule alone is far off here
    np.testing.assert_allclose(sh.project_latlong(fine, 1), exact, atol=1e-3 * exact[0].max())
    big = rng.uniform(0.0, 1.0, (MIN_PROJECTION_HEIGHT, MIN_PROJECTION_WIDTH, 3)).astype(np.float32)
    assert projection_image(big) is big


@pytest.mark.parametrize("value", [3e38, -3e38, 1e30])
def test_texels_that_overflow_float32_arithmetic_are_refused(tmp_path, capsys, value):
    image = np.ones((4, 8, 3), np.float32)
    image[1, 2, 0] = value
    path = write_exr(tmp_path / "huge.exr", image)
    with pytest.raises(ImageError, match="too large for float32 arithmetic .first at row 1, column 2"):
        read_exr(path, allow_negative=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no numpy overflow warning on the way
        rc, out, err = run(capsys, "sh", str(path))
    assert rc == 2 and "too large for float32" in one_line(err) and "inf" not in out + err
    manifest = tmp_path / "scene.toml"
    manifest.write_text(f'[[mesh]]\npath = "box.obj"\n[environment]\npath = "{path.name}"\n')
    (tmp_path / "box.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SceneError, match="too large for float32"):
        scenes.resolve(manifest)


def test_bright_but_finite_texels_are_kept(tmp_path):
    image = np.ones((4, 8, 3), np.float32)
    image[0, 0] = 1e9  # brighter than the sun's disc
    assert read_exr(write_exr(tmp_path / "bright.exr", image))[0, 0, 0] == np.float32(1e9)
    assert MAX_TEXEL > 1e20


def test_truncated_exr_is_one_line_and_prints_nothing_else(tmp_path, capfd):
    image = np.random.default_rng(3).uniform(0.0, 1.0, (32, 64, 3)).astype(np.float32)
    data = write_exr(tmp_path / "ok.exr", image).read_bytes()
    for cut in (len(data) // 2, len(data) - 10):
        bad = tmp_path / f"cut{cut}.exr"
        bad.write_bytes(data[:cut])
        with pytest.raises(ImageError, match="truncated or corrupt"):
            read_exr(bad)
        captured = capfd.readouterr()
        assert captured.out == "" and captured.err == ""  # the library's own lines are not shown
        rc = cli.main(["sh", str(bad)])
        captured = capfd.readouterr()
        assert rc == 2 and captured.out == ""
        assert one_line(captured.err).startswith(f"shprobe sh: error: {bad}: cannot read EXR, truncated or corrupt")


# --------------------------------------------------------------------------- render of another scene's volume


def test_render_refuses_another_scenes_volume(inputs, capsys):
    from shprobe.camera import Camera
    from shprobe.render import render
    from shprobe.volume import ProbeVolume

    d = inputs
    vol = ProbeVolume.load(d / "vol.npz")
    vol.scene_fingerprint = scenes.load("two_rooms").fingerprint()
    foreign = vol.save(d / "two_rooms.npz")
    cornell = scenes.load("cornell_box")
    cam = Camera(eye=(0.278, 0.273, -0.8), target=(0.278, 0.273, 0.28), fov_y=39.3, width=8, height=6)
    with pytest.raises(InvalidArgumentError, match="baked for another scene"):
        render(cornell, vol, cam)
    rc, _, err = run(capsys, "render", "cornell_box", str(foreign), "--mode", "full", *CAMERA, "-o", str(d / "x.exr"))
    line = one_line(err)
    assert rc == 2 and str(foreign) in line and "another scene than cornell_box" in line
    assert not (d / "x.exr").exists()
    vol.scene_fingerprint = cornell.fingerprint()  # its own scene renders
    assert render(cornell, vol, cam).shape == (6, 8, 3)


def test_atomic_writes_follow_links_and_refuse_devices(tmp_path):
    """A link's target file is replaced (the link stays); a FIFO or device is refused, untouched."""
    import os

    from shprobe._io import atomic_path
    from shprobe.errors import ShprobeFileError

    real = tmp_path / "real.txt"
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    with atomic_path(link) as tmp:
        tmp.write_text("new")
    assert link.is_symlink() and real.read_text() == "new"
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    try:
        with atomic_path(fifo) as tmp:
            tmp.write_text("x")
    except ShprobeFileError as exc:
        assert "not a regular file" in str(exc)
    else:
        raise AssertionError("a FIFO was replaced")
    assert fifo.exists() and not fifo.is_file() and sorted(p.name for p in tmp_path.iterdir()) == [
        "fifo", "link.txt", "real.txt"]


def test_bad_exposure_fails_before_the_render(tmp_path, capsys):
    from shprobe.cli import main

    out = tmp_path / "y.exr"
    rc = main(["render", "cornell_box", "--reference", "--spp", "1", "--size", "8", "8", "-o", str(out),
               "--png", str(tmp_path / "y.png"), "--exposure", "100"])
    assert rc == 2 and not out.exists()
    assert "--exposure" in capsys.readouterr().err
