"""``shprobe validate`` end to end (quick sizes) and its bad-input paths."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import shprobe
from shprobe.cli import main
from shprobe.errors import InvalidArgumentError
from shprobe.grid import ProbeGrid
from shprobe.validation.report import FIGURES


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    """One quick Cornell-box run through the CLI, with a report."""
    out = tmp_path_factory.mktemp("validate") / "report"
    code = main(["validate", "cornell_box", "--quick", "--report", str(out), "--no-progress"])
    return code, out


def test_quick_run_writes_every_file(quick_report):
    from PIL import Image

    code, out = quick_report
    assert code == 0
    names = {p.name for p in out.iterdir()}
    assert {"report.md", "metrics.json", *FIGURES} <= names
    assert not [n for n in names if n.startswith(".")], "temporary files left behind"
    for name in FIGURES:
        with Image.open(out / name) as im:
            assert im.format == "PNG" and im.size[0] >= 32 and im.size[1] >= 32
            pixels = np.asarray(im.convert("RGB"), np.float64)
            assert pixels.std() > 1.0, f"{name} is blank"
    text = (out / "report.md").read_text()
    for name in FIGURES:
        assert f"]({name})" in text
    assert "## Headline" in text and "Quick run" in text


def test_quick_run_metrics_are_sane(quick_report):
    _, out = quick_report
    m = json.loads((out / "metrics.json").read_text())
    assert m["scene"] == "cornell_box"
    assert m["points"]["total"] == 400 and m["points"]["surface"] + m["points"]["free"] == 400
    lum = m["irradiance"]["luminance"]
    assert 0.0 <= lum["median"] <= lum["p90"] <= lum["p95"] <= lum["max"]
    # a probe volume of the Cornell box is right within a factor of two at most points
    assert lum["median"] < 0.5 and abs(lum["bias"]) < 0.5
    for channel in ("r", "g", "b"):
        assert m["irradiance"][channel]["count"] == 400
    a = m["attribution"]
    parts = [a[k] for k in ("reference_noise", "bake_noise", "sh_truncation", "bake_bias", "interpolation")]
    assert all(p is not None and p >= 0.0 for p in parts)
    assert a["total"] > 0.0
    assert set(m["truncation"]["encodings"]) >= {"L1", "L2", "L2 windowed", "L3", "L4"}
    models = {m.value for m in shprobe.GlossyModel}
    assert len(m["glossy"]) == 12 * len(models) and {g["model"] for g in m["glossy"]} == models
    assert {g["source"] for g in m["glossy"]} == {"volume", "local SH L2", "local SH L4"}
    assert sorted({g["roughness"] for g in m["glossy"]}) == [0.25, 0.5, 0.75, 1.0]
    assert [r["rays"] for r in m["convergence"]["rays"]] == [64, 256]
    assert len(m["convergence"]["spacing"]) == 2
    assert [e["name"] for e in m["encodings"]][:3] == ["L1", "L2", "L2 windowed"]
    assert m["images"]["pixel_stats"]["count"] == 32 * 32
    assert m["leak"] is None
    names = [c["name"] for c in m["checks"]]
    assert "irradiance median relative error" in names and "irradiance p95 relative error" in names


def test_leak_metric_on_two_rooms():
    from shprobe.validation import ValidateSettings, validate

    s = ValidateSettings.quick(glossy=False, convergence=False, encodings=False, images=False, attribution=False)
    r = validate("two_rooms", settings=s)
    lk = r.leak
    assert lk is not None and lk["dark_points"] > 20 and lk["lit_points"] > 20
    assert lk["lit_room"][0] == [0.0, 0.0, 0.0]  # the light hangs in room A
    assert lk["lit_mean_ref"] > 0 and lk["dark_mean_ref"] < lk["lit_mean_ref"]
    # the leak is the dark room's excess over the lit room's level
    expected = (lk["dark_mean_probe"] - lk["dark_mean_ref"]) / lk["lit_mean_ref"]
    assert lk["leak"] == pytest.approx(expected, rel=1e-9, abs=1e-12)
    assert any(c.name.startswith("leak") for c in r.checks)
    json.dumps(r.to_dict(), allow_nan=False)


@pytest.fixture(scope="module")
def furnace_volume(tmp_path_factory):
    """A tiny volume of the furnace (another scene than the Cornell box)."""
    from shprobe.bake import bake
    from shprobe.scenes import load

    scene = load("furnace")
    vol = bake(scene, ProbeGrid.fit(scene, resolution=(2, 2, 2)), shprobe.BakeSettings(rays_per_probe=128))
    return vol.save(tmp_path_factory.mktemp("vol") / "furnace.npz")


def test_missing_volume_file(tmp_path, capsys):
    missing = tmp_path / "nope.npz"
    assert main(["validate", "cornell_box", "--volume", str(missing), "--quick"]) == 2
    err = capsys.readouterr().err
    assert "nope.npz" in err and "no such file" in err and "Traceback" not in err


def test_volume_of_another_scene(furnace_volume, capsys):
    assert main(["validate", "cornell_box", "--volume", str(furnace_volume), "--quick"]) == 2
    err = capsys.readouterr().err.strip()
    assert "furnace.npz" in err and "another scene" in err and len(err.splitlines()) == 1


def test_volume_of_another_scene_from_python(furnace_volume):
    from shprobe.validation import ValidateSettings, validate

    with pytest.raises(InvalidArgumentError, match="another scene"):
        validate("cornell_box", volume=furnace_volume, settings=ValidateSettings.quick())


def test_volume_of_its_own_scene_validates(furnace_volume, capsys):
    code = main(["validate", "furnace", "--volume", str(furnace_volume), "--quick", "--points", "100", "--no-progress"])
    assert code == 0
    assert "furnace: 100 points" in capsys.readouterr().out


@pytest.mark.parametrize("flag,value", [("--points", "0"), ("--points", "-5"), ("--spp", "0"), ("--spp", "-1"),
                                        ("--rays", "0")])
def test_non_positive_sizes(flag, value, capsys):
    assert main(["validate", "cornell_box", "--quick", flag, value]) == 2
    err = capsys.readouterr().err
    assert flag in err and "positive" in err


def test_bake_options_conflict_with_a_volume(furnace_volume, capsys):
    assert main(["validate", "furnace", "--volume", str(furnace_volume), "--rays", "64"]) == 2
    assert "--rays" in capsys.readouterr().err


def test_result_json_has_no_nan():
    from shprobe.validation import ValidateSettings, validate

    s = ValidateSettings.quick(points=60, glossy=False, convergence=False, encodings=False, images=False,
                               attribution=False, free_fraction=0.0)
    r = validate("cornell_box", settings=s)
    d = json.loads(r.to_json())
    # no free points: that kind's stats are empty, serialised as null rather than NaN
    assert d["by_kind"]["free"]["count"] == 0 and d["by_kind"]["free"]["median"] is None
    assert math.isfinite(d["irradiance"]["luminance"]["median"])


def test_validate_runs_on_each_device(device):
    """Bake, query and shade on the device; the metrics agree in kind with the CPU defaults."""
    from shprobe.validation import ValidateSettings, validate

    s = ValidateSettings.quick(points=120, convergence=False, encodings=False, images=False, attribution=False,
                               glossy_local=False, roughness=(0.5,))
    r = validate("cornell_box", settings=s, device=device)
    assert r.points["total"] == 120
    lum = r.irradiance.luminance
    assert math.isfinite(lum.median) and 0.0 <= lum.median < 0.5
    assert len(r.glossy) == len(shprobe.GlossyModel) and all(g["source"] == "volume" for g in r.glossy)


def test_switching_a_study_off_leaves_the_others_unchanged():
    from shprobe.validation import ValidateSettings, validate

    base = dict(points=80, convergence=False, encodings=False, images=False, glossy_local=False, roughness=(0.5,))
    with_centres = validate("cornell_box", settings=ValidateSettings.quick(**base))
    without = validate("cornell_box", settings=ValidateSettings.quick(attribution=False, **base))
    assert with_centres.irradiance == without.irradiance
    assert [g["stats"] for g in with_centres.glossy] == [g["stats"] for g in without.glossy]
    assert without.truncation is None and with_centres.truncation is not None


def test_strict_exit_status_follows_the_checks(tmp_path, capsys):
    """--strict exits 1 exactly when a check in metrics.json misses its limit."""
    import json

    vol = tmp_path / "v.npz"
    assert main(["bake", "cornell_box", "--resolution", "3", "3", "3", "--rays", "64", "--no-progress",
                 "-o", str(vol)]) == 0
    out = tmp_path / "rep"
    code = main(["validate", "cornell_box", "--volume", str(vol), "--quick", "--strict", "--no-progress",
                 "--report", str(out)])
    checks = json.loads((out / "metrics.json").read_text())["checks"]
    assert checks, "the Cornell box has accuracy targets"
    assert code == (0 if all(c["passed"] for c in checks) else 1)
    capsys.readouterr()


def test_full_run_figures_agree_with_the_kept_metrics():
    """The figures `validate --quick` quotes for a built-in scene are those of its kept full run."""
    import json
    from pathlib import Path

    from shprobe.validation import full_run_figures

    docs = Path(__file__).resolve().parent.parent / "docs" / "accuracy"
    for scene in ("cornell_box", "two_rooms", "courtyard", "furnace", "box_field", "atrium"):
        fig = full_run_figures(scene)
        lum = json.loads((docs / f"{scene}_adaptive.metrics.json").read_text())["irradiance"]["luminance"]
        assert abs(fig["median"] - lum["median"]) < 1e-4 and abs(fig["p95"] - lum["p95"]) < 1e-4
    assert full_run_figures("no_such_scene") is None
