"""Least-squares probe fitting (:mod:`shprobe.fit`): the Warp solver against a float64 scipy solve, the
operators against numpy, recovery of representable lighting, determinism, bad input, the CLI, and an
in-scene check against the Embree reference."""

from __future__ import annotations

import dataclasses
import importlib

import numpy as np
import pytest
import warp as wp

from _query_volumes import random_volume
from shprobe import conventions as cv
from shprobe._arrays import resolve_device
from shprobe.errors import FitError, ShprobeError
from shprobe.fit import (PRIOR_LADDER, FitOptions, FitSamples, FitWarning, _DeviceProblem, assemble, blend_rows,
                         data_residual, fitted_volume, holdout_split, select_strength, solve, solve_rounds)
from shprobe.volume import ProbeState, ProbeVolume

fit_module = importlib.import_module("shprobe.fit")  # shprobe.fit is also the function
kfit = importlib.import_module("shprobe.kernels.fit")


# --------------------------------------------------------------------------- synthetic problems


def _samples(volume: ProbeVolume, rng, count: int, *, free_fraction: float = 0.3) -> FitSamples:
    """Random points inside the lattice, random normals and random target SH (order 4: above the volume's)."""
    pos = volume.grid.positions()
    points = rng.uniform(pos.min(axis=0), pos.max(axis=0), size=(count, 3))
    normals = rng.normal(size=(count, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    coeffs = rng.normal(size=(count, cv.coeff_count(4), 3)) * 0.3
    coeffs[:, 0] = np.abs(coeffs[:, 0]) + 3.0
    return FitSamples(points=points, normals=normals, on_surface=rng.uniform(size=count) >= free_fraction,
                      coefficients=coeffs.astype(np.float32), standard_error=np.zeros_like(coeffs, np.float32))


def _problem(device, *, seed: int = 3, count: int = 160, **options):
    rng = np.random.default_rng(seed)
    volume = random_volume(rng, order=2, resolution=(3, 3, 4), spacing=(0.5, 0.4, 0.6))
    opts = FitOptions(prior_weight=0.2, smooth_weight=0.5, **options)
    rows = blend_rows(volume, _samples(volume, rng, count), opts, device=device)
    return volume, rows, assemble(volume, rows, opts)


def _scipy_solution(problem) -> np.ndarray:
    """The float64 reference: ``(A^T A + lambda I (x) B + mu L (x) B) z = A^T e`` assembled in scipy.sparse."""
    sp = pytest.importorskip("scipy.sparse")
    spla = pytest.importorskip("scipy.sparse.linalg")
    k, u = problem.coeff_count, problem.unknown_count
    rows = problem.entry_rows()
    a = sp.csr_matrix(((problem.entry_weight[:, None] * problem.transfer[rows]).ravel(),
                       (np.repeat(rows, k), (problem.entry_unknown[:, None] * k + np.arange(k)).ravel())),
                      shape=(problem.row_count, u * k))  # duplicate entries (clamped corners) add up
    owner = np.repeat(np.arange(u), np.diff(problem.neighbour_start))
    adjacency = sp.csr_matrix((problem.neighbour_weight, (owner, problem.neighbour)), shape=(u, u))
    laplacian = sp.diags(np.asarray(adjacency.sum(axis=1)).ravel()) - adjacency
    h = (a.T @ a + sp.kron(sp.identity(u), sp.diags(problem.prior))
         + sp.kron(laplacian, sp.diags(problem.smooth)))
    return spla.spsolve(h.tocsc(), a.T @ problem.rhs).reshape(u, k, 3)


def test_warp_cg_matches_the_scipy_direct_solve(device):
    _, _, problem = _problem(device)
    z, info = solve(problem, device=device, tolerance=1e-10, max_iterations=2000)
    ref = _scipy_solution(problem)
    assert info.converged
    assert np.linalg.norm(z - ref) <= 1e-4 * np.linalg.norm(ref)


def test_forward_and_adjoint_are_transposes(device):
    _, _, problem = _problem(device)
    dev = resolve_device(device)
    dp = _DeviceProblem(problem, dev, None)
    rng = np.random.default_rng(5)
    z = rng.normal(size=(problem.unknown_count, problem.coeff_count, 3))
    y = rng.normal(size=(problem.row_count, 3))
    az, aty = dp.zeros(problem.row_count), dp.zeros()
    dp.forward(wp.array(z.reshape(-1, 3), dtype=wp.vec3d, device=dev), az)
    dp.adjoint(wp.array(y, dtype=wp.vec3d, device=dev), aty)
    az, aty = az.numpy(), aty.numpy().reshape(z.shape)
    # numpy: A z from the CSR rows, A^T y by scattering each entry
    np.testing.assert_allclose(az, data_residual(problem, z) + problem.rhs, rtol=1e-12, atol=1e-12)
    rows = problem.entry_rows()
    ref = np.zeros_like(z)
    np.add.at(ref, problem.entry_unknown,
              problem.entry_weight[:, None, None] * problem.transfer[rows][:, :, None] * y[rows][:, None, :])
    np.testing.assert_allclose(aty, ref, rtol=1e-12, atol=1e-12)
    lhs, rhs = np.einsum("rm,rm->m", az, y), np.einsum("ukm,ukm->m", z, aty)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-12)


def test_representable_lighting_is_recovered(device):
    """Targets made from known coefficients through the same blend come back under weak regularisation."""
    rng = np.random.default_rng(11)
    volume = random_volume(rng, order=2, resolution=(3, 3, 3), spacing=(0.5, 0.5, 0.5), invalid_fraction=0.0)
    truth = volume.coefficients.astype(np.float64) * rng.uniform(0.7, 1.3, size=(volume.probe_count, 1, 3))
    truth[:, 1:] += rng.normal(size=truth[:, 1:].shape) * 0.2
    opts = FitOptions(prior_weight=1e-7, smooth_weight=0.0, min_corner_weight=0.0, tolerance=1e-12,
                      max_iterations=3000)
    rows = blend_rows(volume, _samples(volume, rng, 400, free_fraction=0.8), opts, device=device)
    blended = fit_module._blended_sh(truth, rows.idx, rows.weights)
    rows.target = np.einsum("rk,rkm->rm", rows.transfer, blended)
    problem, z, fitted, _ = solve_rounds(volume, rows, opts, device=device)
    got = fitted_volume(volume, problem, z, {}).coefficients.astype(np.float64)
    assert np.max(np.abs(got - truth)) <= 1e-3 * np.max(np.abs(truth))
    assert np.max(np.abs(fitted - rows.target)) <= 1e-4 * np.max(np.abs(rows.target))


def test_warm_start_converges_to_the_same_solution(device):
    _, _, problem = _problem(device)
    cold, _ = solve(problem, device=device, tolerance=1e-10, max_iterations=2000)
    warm, info = solve(problem, device=device, tolerance=1e-10, max_iterations=2000, start=0.5 * cold)
    assert info.converged
    assert np.linalg.norm(warm - cold) <= 1e-6 * np.linalg.norm(cold)


# --------------------------------------------------------------------------- held-out validation


def test_holdout_split_is_deterministic_disjoint_and_per_kind():
    rng = np.random.default_rng(0)
    surface = rng.uniform(size=1000) < 0.75
    held = holdout_split(surface, 0.2, seed=7)
    np.testing.assert_array_equal(held, holdout_split(surface, 0.2, seed=7))
    assert not np.array_equal(held, holdout_split(surface, 0.2, seed=8))
    for kind in (surface, ~surface):  # round(f n) of each kind, the rest train
        assert held[kind].sum() == round(0.2 * kind.sum())
    assert not holdout_split(surface, 0.0, seed=7).any()
    # a kind keeps a training sample; one sample is never held out
    assert holdout_split(np.array([True, False, False]), 0.9, seed=1).tolist().count(True) == 1
    assert not holdout_split(np.array([True]), 0.9, seed=1).any()


def _holdout_rows(device, seed: int = 5):
    """A random volume, 600 random samples and their rows, and the held-out mask of the default split."""
    rng = np.random.default_rng(seed)
    volume = random_volume(rng, order=2, resolution=(3, 3, 3), spacing=(0.5, 0.5, 0.5), invalid_fraction=0.0)
    opts = FitOptions(seed=seed, smooth_weight=0.1, tolerance=1e-8)
    samples = _samples(volume, rng, 600, free_fraction=0.3)
    rows = blend_rows(volume, samples, opts, device=device)
    held = holdout_split(samples.on_surface, opts.holdout_fraction, opts.seed)[rows.sample]
    return rng, volume, opts, rows, held


def _blend_of(coefficients, rows):
    return np.einsum("rk,rkm->rm", rows.transfer, fit_module._blended_sh(coefficients, rows.idx, rows.weights))


def test_holdout_statistics_are_weighted_quantiles_on_paired_resamples(device):
    _, _, opts, rows, held = _holdout_rows(device)
    test = fit_module.take_rows(rows, held)
    measure = fit_module.holdout_measure(test, opts)
    base = fit_module.holdout_quantiles(test, test.unfitted, measure)
    e = np.abs(cv.luminance(test.unfitted - test.target)) / measure["denominator"]
    for kind, mask in (("all", slice(None)), ("surface", test.on_surface), ("free", ~test.on_surface)):
        assert base[kind].shape == (1 + fit_module.BOOTSTRAP_REPLICATES, 2)
        order = np.argsort(e[mask], kind="stable")
        cdf = np.cumsum(test.share[mask][order])
        cdf /= cdf[-1]
        for i, q in enumerate((0.5, 0.95)):  # row 0: the held-out set itself, share-weighted
            assert base[kind][0, i] == e[mask][order][np.searchsorted(cdf, q)]
    again = fit_module.holdout_quantiles(test, test.unfitted, measure)
    assert all(np.array_equal(base[k], again[k]) for k in base)
    assert fit_module.holdout_comparison(base, base) == (1.0, [])
    worse = {k: v * 1.01 for k, v in base.items()}
    worse["free"] = base["free"].copy()
    share, names = fit_module.holdout_comparison(worse, base)
    assert share == 0.0 and names == ["all median", "all p95", "surface median", "surface p95"]


def test_a_fit_that_hurts_held_out_samples_is_declined(device):
    """Training targets ask for twice the light; the held-out ones are the bake's own blend (its error there is
    nil), so every strength makes the held-out samples worse and the fit is declined."""
    _, volume, opts, rows, held = _holdout_rows(device)
    rows.target = np.where(held[:, None], rows.unfitted, _blend_of(2.0 * volume.coefficients, rows))
    solution, meta = select_strength(volume, rows, held, opts, device=device)
    assert solution is None and meta["declined"] and meta["chosen_prior_weight"] is None
    assert "baked coefficients are kept" in meta["reason"]
    assert [s["multiple"] for s in meta["ladder"]] == list(PRIOR_LADDER)
    for step in meta["ladder"]:
        held_out = step["held_out"]
        assert held_out["not_worse_share"] == 0.0 and "all median" in held_out["worse"]
        assert step["prior_weight"] == step["multiple"] * opts.prior_weight
        for kind in ("all", "surface", "free"):
            assert held_out["fitted"][kind]["median"] > meta["baked"]["held_out"][kind]["median"] == 0.0
            # the training samples, which ask for the fit, get better
            assert step["training"]["fitted"][kind]["median"] < meta["baked"]["training"][kind]["median"]


def test_a_fit_that_helps_held_out_samples_is_kept_at_the_weakest_strength(device):
    """Targets from lighting the blend can represent (every sample alike): the weakest strength already makes
    every held-out statistic better and is chosen."""
    rng, volume, opts, rows, held = _holdout_rows(device)
    truth = volume.coefficients.astype(np.float64) * rng.uniform(0.7, 1.3, size=(volume.probe_count, 1, 3))
    rows.target = _blend_of(truth, rows)
    solution, meta = select_strength(volume, rows, held, opts, device=device)
    assert solution is not None and not meta["declined"] and meta["chosen_prior_weight"] == opts.prior_weight
    (step,) = meta["ladder"]
    assert step["held_out"]["not_worse_share"] >= fit_module.HOLDOUT_CONFIDENCE
    assert step["held_out"]["worse"] == [] and step["training"]["worse"] == []
    for kind in ("all", "surface", "free"):
        for stat in ("median", "p95"):
            for part in ("held_out", "training"):
                assert step[part]["fitted"][kind][stat] < meta["baked"][part][kind][stat]
    surface_samples = int(np.unique(rows.sample[rows.on_surface]).size)
    assert meta["samples"]["held_out"]["surface"] + meta["samples"]["training"]["surface"] == surface_samples


def test_only_valid_probes_change_and_invalid_ones_are_refilled():
    from shprobe.bake import dilate

    volume, rows, problem = _problem("cpu")
    assert not volume.valid.all()
    np.testing.assert_array_equal(problem.unknown_probe, np.nonzero(volume.valid)[0])
    z, _ = solve(problem)
    fitted = fitted_volume(volume, problem, z, {"note": 1})
    # invalid probes hold their fitted valid neighbours' mean, as a bake's dilation gives
    refilled = fitted.coefficients.copy()
    dilate(volume.grid, volume.valid, {"coefficients": refilled})
    np.testing.assert_array_equal(fitted.coefficients, refilled)
    for name in ("state", "visibility", "standard_error", "offsets", "sample_count"):
        np.testing.assert_array_equal(getattr(fitted, name), getattr(volume, name))
    assert fitted.metadata["fit"] == {"note": 1}


#: One kernel of each module the fit launches (module-level kernels share a module; factories are one each),
#: with the bake's accumulation at the fit's default target order.
CUDA_MODULES = {
    "row weights, dots, axpy": lambda: kfit.row_weights_kernel,
    "forward": lambda: kfit.forward_kernel(2),
    "adjoint": lambda: kfit.adjoint_kernel(2),
    "regularise": lambda: kfit.regularise_kernel(2),
    "block Jacobi": lambda: kfit.block_jacobi_kernel(2),
    "normal blocks": lambda: kfit.normal_blocks_kernel(2),
    "bake accumulate at the target order": lambda: importlib.import_module("shprobe.kernels.bake").accumulate_kernel(
        fit_module.FitOptions().target_order),
}


@pytest.mark.parametrize("name", list(CUDA_MODULES))
def test_fit_kernels_build_for_sm90(cuda_compiler, tmp_path, name):
    """CUDA code generation and compilation, checked without a GPU (Warp's NVRTC)."""
    from _cuda_build import build_ptx

    kernel = CUDA_MODULES[name]()
    text = build_ptx(kernel, tmp_path)
    for k in kernel.module.kernels.values():
        assert k.get_mangled_name() in text, k.key


# --------------------------------------------------------------------------- a scene


@pytest.fixture(scope="module")
def cornell():
    from shprobe.scenes import resolve

    return resolve("cornell_box")


@pytest.fixture(scope="module")
def small_volume(cornell):
    from shprobe.bake import BakeSettings, bake
    from shprobe.grid import ProbeGrid

    grid = ProbeGrid.fit(cornell, resolution=(3, 3, 3))
    return bake(cornell, grid, BakeSettings(rays_per_probe=64, bounces=2, seed=0))


SMALL = dict(samples_per_probe=3, rays_per_sample=32)


def _fit_quietly(*args, **kwargs):
    """:func:`shprobe.fit.fit` with a declined fit's :class:`FitWarning` silenced."""
    import warnings

    from shprobe.fit import fit

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FitWarning)
        return fit(*args, **kwargs)


@pytest.mark.parametrize("holdout", [0.2, 0.0])
def test_same_seed_gives_the_same_bits_whatever_the_thread_count(cornell, small_volume, holdout):
    one = _fit_quietly(cornell, small_volume, options=FitOptions(seed=4, holdout_fraction=holdout, **SMALL), threads=1)
    two = _fit_quietly(cornell, small_volume, options=FitOptions(seed=4, holdout_fraction=holdout, **SMALL), threads=2)
    other = _fit_quietly(cornell, small_volume, options=FitOptions(seed=5, holdout_fraction=0.0, **SMALL), threads=2)
    assert one.coefficients.tobytes() == two.coefficients.tobytes()
    assert one.metadata["fit"]["holdout"] == two.metadata["fit"]["holdout"]
    assert one.coefficients.tobytes() != other.coefficients.tobytes()
    meta = one.metadata["fit"]
    assert meta["options"]["seed"] == 4 and meta["samples"]["total"] == 3 * int(small_volume.valid.sum())
    assert meta["iterations"] > 0
    if holdout == 0.0:
        assert meta["holdout"] is None and not meta["declined"] and meta["prior_weight"] == 1.0
        assert one.coefficients.tobytes() != small_volume.coefficients.tobytes()
        assert meta["residual_norm_after"] < meta["residual_norm_before"]
    else:
        h = meta["holdout"]
        for kind in ("surface", "free"):
            assert h["samples"]["held_out"][kind] + h["samples"]["training"][kind] == meta["samples"][kind]
        tried = [s["multiple"] for s in h["ladder"]]
        assert tried == list(PRIOR_LADDER[:len(tried)])
        assert meta["declined"] == (h["chosen_prior_weight"] is None) == (meta["prior_weight"] is None)
        if meta["declined"]:
            assert tried == list(PRIOR_LADDER)
            assert one.coefficients.tobytes() == small_volume.coefficients.tobytes()


def test_a_declined_fit_returns_the_bake_and_warns(cornell, small_volume, monkeypatch):
    """Nothing can pass a confidence above 1: the fit is declined, says why, and returns the baked bits."""
    from shprobe.fit import fit

    monkeypatch.setattr(importlib.import_module("shprobe.fit.holdout"), "HOLDOUT_CONFIDENCE", 1.01)
    with pytest.warns(FitWarning, match="fit declined"):
        declined = fit(cornell, small_volume, options=FitOptions(**SMALL))
    assert declined.coefficients.tobytes() == small_volume.coefficients.tobytes()
    meta = declined.metadata["fit"]
    assert meta["declined"] and meta["holdout"]["declined"] and meta["rounds"] == []
    assert [s["multiple"] for s in meta["holdout"]["ladder"]] == list(PRIOR_LADDER)
    assert meta["sample_error"]["after"] == meta["sample_error"]["before"]


def test_fitted_volume_saves_and_loads(cornell, small_volume, tmp_path):
    fitted = _fit_quietly(cornell, small_volume, options=FitOptions(**SMALL))
    back = ProbeVolume.load(fitted.save(tmp_path / "fitted.npz"))
    np.testing.assert_array_equal(back.coefficients, fitted.coefficients)
    assert back.metadata["fit"]["samples"] == fitted.metadata["fit"]["samples"]
    assert back.metadata["fit"]["holdout"]["ladder"] == fitted.metadata["fit"]["holdout"]["ladder"]
    assert back.scene_fingerprint == small_volume.scene_fingerprint


def test_bad_inputs_raise_one_error_type(cornell, small_volume):
    from shprobe.fit import fit
    from shprobe.scenes import resolve

    with pytest.raises(FitError, match="another scene"):
        fit(resolve("furnace"), small_volume, options=FitOptions(**SMALL))
    no_valid = dataclasses.replace(small_volume, state=np.full(small_volume.probe_count, ProbeState.INVALID, np.uint8))
    with pytest.raises(FitError, match="no valid probe"):
        fit(cornell, no_valid, options=FitOptions(**SMALL))
    nan = small_volume.coefficients.copy()
    nan[0, 0, 0] = np.nan
    with pytest.raises(FitError, match="NaN"):
        fit(cornell, dataclasses.replace(small_volume, coefficients=nan), options=FitOptions(**SMALL))
    with pytest.raises(FitError, match="samples_per_probe"):
        FitOptions(samples_per_probe=0)
    with pytest.raises(FitError, match="options"):
        fit(cornell, small_volume, options={"samples_per_probe": 2})
    assert issubclass(FitError, ShprobeError)


@pytest.mark.parametrize("field, value", [("free_fraction", 1.5), ("prior_weight", 0.0), ("smooth_weight", -1.0),
                                          ("rays_per_sample", 1), ("seed", -1), ("tolerance", 0.0),
                                          ("samples_per_probe", True), ("ray_fraction", float("nan")),
                                          ("target_order", 9), ("robust_tuning", 0.0),
                                          ("holdout_fraction", 0.95), ("holdout_fraction", -0.1)])
def test_options_are_checked(field, value):
    with pytest.raises(FitError, match=field):
        FitOptions(**{field: value})


def test_options_round_trip():
    opts = FitOptions(samples_per_probe=4, prior_weight=0.5, robust_tuning=None)
    assert FitOptions.from_dict(opts.to_dict()) == opts


def test_fit_reduces_the_error_at_independent_reference_points(cornell):
    """A coarse Cornell volume: the fitted surface irradiance is closer to the Embree reference than the
    bake's, at points drawn apart from the fit's samples, by more than the reference's noise can explain
    (the least-squares fit itself, without the hold-out, which on these few samples may decline)."""
    from shprobe import reference
    from shprobe.bake import BakeSettings, bake
    from shprobe.fit import fit
    from shprobe.query import irradiance
    from shprobe.validation import default_grid, luminance_stderr, query_points

    volume = bake(cornell, default_grid(cornell, spacing_fraction=1.0 / 6.0),
                  BakeSettings(rays_per_probe=256, bounces=8, seed=1))
    fitted = fit(cornell, volume, options=FitOptions(samples_per_probe=8, rays_per_sample=128, seed=2,
                                                     holdout_fraction=0.0))
    query = query_points(cornell, 300, seed=99, free_fraction=0.0, volume=volume)
    ref = reference.irradiance(cornell, query.points, query.normals, spp=256, seed=7, progress=False)
    lum_ref = cv.luminance(ref.mean)
    den = np.maximum(lum_ref, 0.05 * lum_ref.mean())
    rel_se = luminance_stderr(ref.stderr) / den

    def rel(v):
        return (cv.luminance(np.asarray(irradiance(v, query.points, query.normals), np.float64)) - lum_ref) / den

    before, after = rel(volume), rel(fitted)
    gain = np.mean(before**2) - np.mean(after**2)
    # the reference's error e_i enters the difference of the squared errors as 2 e_i (after_i - before_i)
    tolerance = 3.0 * 2.0 * np.sqrt(np.sum((rel_se * (after - before)) ** 2)) / before.size
    assert gain > tolerance, (np.sqrt(np.mean(before**2)), np.sqrt(np.mean(after**2)), tolerance)
    assert np.median(np.abs(after)) < np.median(np.abs(before))


# --------------------------------------------------------------------------- command line


@pytest.fixture(scope="module")
def small_volume_file(small_volume, tmp_path_factory):
    return small_volume.save(tmp_path_factory.mktemp("fit") / "small.npz")


def test_cli_fit_writes_a_loadable_volume(small_volume_file, tmp_path, capsys):
    from shprobe.cli import main

    out = tmp_path / "fitted.npz"
    code = main(["fit", "cornell_box", str(small_volume_file), "-o", str(out), "--samples-per-probe", "2",
                 "--rays-per-sample", "32", "--no-progress"])
    assert code == 0
    assert "wrote" in capsys.readouterr().out
    fitted = ProbeVolume.load(out)
    assert fitted.metadata["fit"]["samples"]["total"] == 2 * 27


@pytest.mark.parametrize("argv, needle", [
    (["furnace"], "another scene"),
    (["cornell_box", "--prior-weight", "0"], "prior_weight"),
    (["cornell_box", "--samples-per-probe", "0"], "samples_per_probe"),
    (["cornell_box", "--holdout-fraction", "1"], "holdout_fraction"),
])
def test_cli_fit_bad_input_is_one_line(small_volume_file, tmp_path, capsys, argv, needle):
    from shprobe.cli import main

    code = main(["fit", argv[0], str(small_volume_file), "-o", str(tmp_path / "f.npz"), "--no-progress", *argv[1:]])
    err = capsys.readouterr().err.strip()
    assert code != 0
    assert len(err.splitlines()) == 1 and needle in err and "Traceback" not in err
    assert not (tmp_path / "f.npz").exists()


def test_cli_fit_refuses_a_missing_volume(tmp_path, capsys):
    from shprobe.cli import main

    code = main(["fit", "cornell_box", str(tmp_path / "none.npz"), "-o", str(tmp_path / "f.npz")])
    assert code != 0 and len(capsys.readouterr().err.strip().splitlines()) == 1


def test_cli_bake_fit(tmp_path, capsys):
    from shprobe.cli import main

    out = tmp_path / "baked.npz"
    code = main(["bake", "cornell_box", "-o", str(out), "--resolution", "3", "3", "3", "--rays", "32",
                 "--bounces", "1", "--fit", "--no-progress"])
    assert code == 0
    assert "fitted:" in capsys.readouterr().out
    assert "fit" in ProbeVolume.load(out).metadata


def test_validate_fit_reports_both_volumes_at_the_same_points(tmp_path):
    from shprobe.validation import ValidateSettings, validate, write_report

    s = ValidateSettings.quick(points=120, fit=True, glossy=False, convergence=False, encodings=False, images=False,
                               attribution=False)
    r = validate("cornell_box", settings=s)
    f = r.fit
    assert set(f) >= {"unfitted", "fitted", "samples", "fit_seconds"}
    for kind in ("all", "surface", "free"):
        assert f["unfitted"][kind].count == f["fitted"][kind].count
    # the unfitted side is the validation's own result at the same points
    assert f["unfitted"]["all"].median == r.irradiance.luminance.median
    assert r.data.fitted_volume is not None and r.data.e_fitted.shape == (120, 3)
    write_report(r, tmp_path / "report")
    assert "Fitted volume" in (tmp_path / "report" / "report.md").read_text()
    assert r.to_dict()["fit"]["fitted"]["all"]["count"] == 120
