"""``shprobe query``: .npy in, .npy out, one-line errors and nothing written on failure."""

from __future__ import annotations

import numpy as np

from shprobe import cli, query
from shprobe.blend import BlendOptions

from _query_volumes import random_volume


def _files(tmp_path, rng, n=200):
    vol = random_volume(rng)
    vpath = vol.save(tmp_path / "vol.npz")
    points = vol.grid.positions()[rng.integers(0, vol.probe_count, n)] + rng.normal(size=(n, 3)) * 0.3
    normals = rng.normal(size=(n, 3))
    np.save(tmp_path / "p.npy", points)
    np.save(tmp_path / "n.npy", normals)
    return vol, vpath, points, normals


def test_query_command_writes_the_irradiance(tmp_path, rng, capsys):
    vol, vpath, points, normals = _files(tmp_path, rng)
    out = tmp_path / "e.npy"
    rc = cli.main(["query", str(vpath), "--points", str(tmp_path / "p.npy"), "--normals", str(tmp_path / "n.npy"),
                   "-o", str(out)])
    assert rc == 0 and "200 points" in capsys.readouterr().out
    e = np.load(out)
    assert e.shape == (200, 3) and e.dtype == np.float32
    np.testing.assert_array_equal(e, query.irradiance(vol, points, normals))
    rc = cli.main(["query", str(vpath), "--points", str(tmp_path / "p.npy"), "--normals", str(tmp_path / "n.npy"),
                   "-o", str(out), "--no-visibility", "--no-backface", "--no-validity"])
    assert rc == 0
    np.testing.assert_array_equal(np.load(out), query.irradiance(
        vol, points, normals, blend=BlendOptions(validity=False, backface=False, visibility=False)))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.npy", "n.npy", "p.npy", "vol.npz"]


def test_query_command_errors(tmp_path, rng, capsys):
    vol, vpath, points, normals = _files(tmp_path, rng)
    out = tmp_path / "e.npy"
    base = ["query", str(vpath), "--normals", str(tmp_path / "n.npy"), "-o", str(out)]
    np.save(tmp_path / "bad.npy", points[:, :2])
    assert cli.main(base + ["--points", str(tmp_path / "bad.npy")]) == 2
    err = capsys.readouterr().err
    assert "--points" in err and "bad.npy" in err and len(err.strip().splitlines()) == 1
    assert cli.main(base + ["--points", str(tmp_path / "missing.npy")]) == 2
    assert "missing.npy" in capsys.readouterr().err
    nanpts = points.copy()
    nanpts[3, 1] = np.nan
    np.save(tmp_path / "nan.npy", nanpts)
    assert cli.main(base + ["--points", str(tmp_path / "nan.npy")]) == 2
    assert "NaN" in capsys.readouterr().err
    assert cli.main(base + ["--points", str(tmp_path / "p.npy"), "--normal-bias", "nan"]) == 2
    assert capsys.readouterr().err.strip().startswith("shprobe query: error: --normal-bias:")
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(vpath.read_bytes()[:300])
    rc = cli.main(["query", str(truncated), "--points", str(tmp_path / "p.npy"), "--normals", str(tmp_path / "n.npy"),
                   "-o", str(out)])
    assert rc == 2 and "trunc.npz" in capsys.readouterr().err
    assert not out.exists() and not list(tmp_path.glob(".e.npy*"))
