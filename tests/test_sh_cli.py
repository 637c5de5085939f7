"""``shprobe sh``: coefficients, JSON, truncation error, irradiance map, one-line errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from shprobe import cli
from shprobe import conventions as cv
from shprobe import encodings as enc
from shprobe import envmap, sh
from shprobe.envmap import procedural_sky
from shprobe.imageio import read_exr, write_exr


ASSETS = Path(__file__).resolve().parent / "assets"


def run_json(capsys, *argv):
    rc = cli.main(["sh", *argv, "--json"])
    out = capsys.readouterr().out
    assert rc == 0
    return json.loads(out)


def test_procedural_sky_table(capsys):
    rc = cli.main(["sh", "--order", "2"])
    out = capsys.readouterr().out
    assert rc == 0
    assert "procedural sky" in out and "truncation error" in out
    rows = [line for line in out.splitlines() if line.strip()[:1].isdigit()]
    assert len(rows) == 9


def test_procedural_sky_json_matches_library(capsys):
    doc = run_json(capsys, "--order", "2")
    assert doc["order"] == 2 and doc["channels"] == ["R", "G", "B"]
    assert "Condon-Shortley" in doc["conventions"]["basis"]
    coeffs = np.array([c["value"] for c in doc["coefficients"]])
    assert coeffs.shape == (9, 3)
    assert [(c["l"], c["m"]) for c in doc["coefficients"]] == [cv.sh_lm(k) for k in range(9)]
    np.testing.assert_allclose(coeffs, sh.project_latlong(procedural_sky(), 2), rtol=1e-12)
    err = doc["truncation_error"]
    assert err["normals"] == 1000 and 0.0 < err["mean"] <= err["max"]


def test_sunset_json_truncation_error(capsys, hdri_path):
    """Order-2 irradiance of sunset.exr misses the brute-force convolution by about 1% on average."""
    doc = run_json(capsys, str(hdri_path("sunset")), "--order", "2")
    assert len(doc["coefficients"]) == 9 and all(len(c["value"]) == 3 for c in doc["coefficients"])
    err = doc["truncation_error"]
    # independently measured (128x64 texels, luminance): about 1% mean
    assert 0.008 < err["mean"] < 0.013
    assert err["max"] > err["mean"]


def test_studio_truncation_error(capsys, hdri_path):
    """studio.exr has a few small bright lights: order 2 misses by about 8% on average."""
    err = run_json(capsys, str(hdri_path("studio")), "--order", "2")["truncation_error"]
    assert 0.065 < err["mean"] < 0.095


@pytest.mark.parametrize("name, low, high", [("sunset", 0.008, 0.013), ("studio", 0.065, 0.095)])
def test_truncation_error_on_bundled_downsamples(name, low, high, capsys):
    """The 128x64 copies in tests/assets (always present) give the same errors as the full maps."""
    err = run_json(capsys, str(ASSETS / f"{name}_128x64.exr"), "--order", "2")["truncation_error"]
    assert low < err["mean"] < high


@pytest.mark.parametrize("name", ["sunset", "studio"])
def test_truncation_error_equals_an_independent_convolution(name, capsys):
    """The reported error, recomputed here in float64: texel-by-texel cosine convolution
    against the float64 SH irradiance of the reported coefficients, same 1000 normals."""
    from shprobe.imageio import read_exr

    path = ASSETS / f"{name}_128x64.exr"
    doc = run_json(capsys, str(path), "--order", "2")
    coeffs = np.array([c["value"] for c in doc["coefficients"]])
    img = read_exr(path).astype(np.float64)
    h, w, _ = img.shape
    lum = img @ cv.LUMINANCE_WEIGHTS  # [H, W]
    texel_dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    texel_power = (lum * cv.latlong_texel_solid_angles(h, w)[:, None]).reshape(-1)
    normals = sh.fibonacci_sphere(1000)
    e_ref = np.maximum(normals @ texel_dirs.T, 0.0) @ texel_power
    e_sh = sh.irradiance_f64(coeffs, normals) @ cv.LUMINANCE_WEIGHTS
    rel = np.abs(e_sh - e_ref) / e_ref.mean()
    err = doc["truncation_error"]
    # the CLI evaluates E_sh with the float32 Warp kernel
    np.testing.assert_allclose([err["mean"], err["max"]], [rel.mean(), rel.max()], rtol=1e-4)


def test_irradiance_out_and_window(tmp_path, capsys):
    out = tmp_path / "sub" / "E.exr"
    doc = run_json(capsys, "--order", "3", "--window", "hann", "--irradiance-out", str(out), "--irradiance-width", "64")
    assert doc["window"] == {"kind": "hann", "cutoff": 4.0}
    img = read_exr(out)
    assert img.shape == (32, 64, 3)
    coeffs = np.array([c["value"] for c in doc["coefficients"]])
    np.testing.assert_allclose(coeffs, sh.window(sh.project_latlong(procedural_sky(), 3), "hann"), rtol=1e-12)
    dirs = cv.latlong_texel_directions(32, 64).reshape(-1, 3)
    np.testing.assert_allclose(img.reshape(-1, 3), sh.irradiance_f64(coeffs, dirs), rtol=1e-5, atol=1e-5)
    assert not list(out.parent.glob(".E.exr*"))  # no temporary left behind


def test_auto_window_reports_cutoff(capsys):
    """The sky's sun makes the plain order-2 irradiance ring below zero; auto picks a window that stops it."""
    plain = run_json(capsys, "--order", "2")
    assert plain["truncation_error"]["min_irradiance_sh"] < 0.0
    doc = run_json(capsys, "--order", "2", "--window", "auto")
    assert doc["window"]["kind"] == "auto" and doc["window"]["cutoff"] > 1.0
    assert doc["truncation_error"]["min_irradiance_sh"] >= 0.0
    coeffs = np.array([c["value"] for c in doc["coefficients"]])
    expected = sh.window(sh.project_latlong(procedural_sky(), 2), "lanczos", cutoff=doc["window"]["cutoff"])
    np.testing.assert_allclose(coeffs, expected, rtol=1e-12)


def test_box_downsample_preserves_the_integral(rng):
    img = rng.random((100, 300, 3))
    small = envmap.box_downsample(img, 64, 128)
    assert small.shape == (64, 128, 3)

    def integral(x):
        h, w = x.shape[:2]
        return np.einsum("hwc,h->c", x, cv.latlong_texel_solid_angles(h, w))

    np.testing.assert_allclose(integral(small), integral(img), rtol=1e-12)
    # an exact 8x box of a 512x1024 map equals the solid-angle-weighted mean of each 8x8 tile
    big = rng.random((64, 128, 1))
    tiles = envmap.box_downsample(big, 8, 16)
    sa = cv.latlong_texel_solid_angles(64, 128)[:8]
    np.testing.assert_allclose(tiles[0, 0, 0], np.sum(big[:8, :8, 0] * sa[:, None]) / (8 * sa.sum()), rtol=1e-12)


def test_encodings_table_json(capsys):
    """``--encoding all``: every encoding's storage and error; each row's error recomputed here from its
    floats (float64 decoding) against a texel-by-texel convolution of the 128x64 map."""
    path = ASSETS / "studio_128x64.exr"
    doc = run_json(capsys, str(path), "--encoding", "all")
    rows = {r["encoding"]: r for r in doc["encodings"]}
    assert list(rows) == [k.value for k in enc.EncodingKind] and doc["normals"] == 1000
    assert {k: r["floats"] for k, r in rows.items()} == {
        "l1": 12, "zh3-hallucinate": 12, "zh3": 15, "zh3-lum": 15, "l2": 27, "l2-window": 27, "l3": 48, "l4": 75,
        "l2+caps": 51}
    assert all(r["floats_per_channel"] == r["floats"] / 3 and len(r["params"]) == r["floats"] for r in rows.values())
    img = read_exr(path).astype(np.float64)
    normals = sh.fibonacci_sphere(1000)
    e_ref = envmap.brute_force_irradiance(img, normals) @ cv.LUMINANCE_WEIGHTS
    for kind, row in rows.items():
        e = enc.Encoding.from_array(kind, row["params"]).irradiance_f64(normals) @ cv.LUMINANCE_WEIGHTS
        rel = np.abs(e - e_ref) / e_ref.mean()
        np.testing.assert_allclose([row["mean"], row["max"]], [rel.mean(), rel.max()], rtol=1e-3, atol=1e-6)
    # one reference for both: the l2 row is --order 2's truncation error
    plain = run_json(capsys, str(path), "--order", "2")["truncation_error"]
    assert rows["l2"]["mean"] == pytest.approx(plain["mean"], rel=1e-6)
    # within twice L2's storage, the caps meet 1% mean and 5% max where L2 misses by 8%
    best = rows["l2+caps"]
    assert best["floats"] <= 2 * rows["l2"]["floats"] and best["mean"] <= 0.01 and best["max"] <= 0.05
    assert rows["l2"]["mean"] > 0.05 and len(best["caps"]) == enc.MAX_CAPS


def test_encodings_table_text(capsys):
    rc = cli.main(["sh", str(ASSETS / "sunset_128x64.exr"), "--encoding", "all"])
    out = capsys.readouterr().out
    assert rc == 0
    rows = [line.split() for line in out.splitlines() if line.startswith("  ") and not line.startswith("    ")]
    assert [r[0] for r in rows[1:]] == [k.value for k in enc.EncodingKind]
    assert rows[0] == ["encoding", "floats", "per", "channel", "mean", "max"]
    assert all(r[3].endswith("%") and r[4].endswith("%") for r in rows[1:])
    assert "cap: direction" in out and "E_ref:" in out


def test_encoding_irradiance_out(tmp_path, capsys):
    """``--irradiance-out`` with one encoding writes that encoding's irradiance."""
    out = tmp_path / "E.exr"
    doc = run_json(capsys, str(ASSETS / "studio_128x64.exr"), "--encoding", "l2+caps", "--irradiance-out", str(out),
                   "--irradiance-width", "64")
    (row,) = doc["encodings"]
    assert row["min_irradiance"] > 0.0  # nothing for the EXR reader to clamp
    dirs = cv.latlong_texel_directions(32, 64).reshape(-1, 3)
    expected = enc.Encoding.from_array("l2+caps", row["params"]).irradiance_f64(dirs)
    np.testing.assert_allclose(read_exr(out).reshape(-1, 3), expected, rtol=1e-4, atol=1e-5 * expected.max())


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["sh", "/nonexistent/sky.exr"], "no such file"),
        (["sh", "--order", "9"], "--order"),
        (["sh", "--order", "-1"], "--order"),
        (["sh", "--encoding", "l5"], "--encoding"),
        (["sh", "--encoding", "all", "--order", "2"], "--encoding"),
        (["sh", "--encoding", "l2", "--window", "hann"], "--encoding"),
        (["sh", "--encoding", "all", "--irradiance-out", "/tmp/shprobe-never-written.exr"], "--irradiance-out"),
    ],
)
def test_bad_input_one_line_error(argv, fragment, capsys):
    rc = cli.main(argv)
    err = capsys.readouterr().err
    assert rc != 0
    assert fragment in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_not_an_exr(tmp_path, capsys):
    bad = tmp_path / "sky.exr"
    bad.write_text("this is not an image\n")
    rc = cli.main(["sh", str(bad)])
    err = capsys.readouterr().err
    assert rc != 0 and "not an OpenEXR file" in err and len(err.strip().splitlines()) == 1


def test_small_exr_round_trip(tmp_path, capsys):
    """A map smaller than 128x64 is convolved as it is."""
    img = procedural_sky(32, 64)
    path = tmp_path / "small.exr"
    write_exr(path, img)
    doc = run_json(capsys, str(path), "--order", "1")
    assert doc["image_size"] == [64, 32] and len(doc["coefficients"]) == 4
