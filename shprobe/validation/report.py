"""The validation report: ``report.md``, ``metrics.json`` and figures, written atomically.

:func:`write_report` takes the :class:`~shprobe.validation.result.ValidationResult` of
:func:`shprobe.validation.validate` (with its ``data``) and writes into a directory:

``metrics.json``        every number of the result
``report.md``           the headline figures against their targets, the tables, the figures
``reference.png``       the Embree reference render (tone-mapped)
``probe.png``           the same view rendered from the probe volume (:func:`shprobe.render.render`, diffuse)
``error_heatmap.png``   per-pixel relative error of the two renders, with a colour bar
``scatter.png``         E_ref against E_probe (luminance) at the query points
``convergence.png``     error against rays per probe and against probe spacing
``probes.png``          probe positions and states over the scene, two projections
``probe_levels.png``    an adaptive volume's probes by octree level (and the stitched ones), two projections
``validity.png``        the render's view, surfaces coloured by the states of the probes they blend
``error_breakdown.png`` error by distance to the nearest surface and by encoding

``report.md`` is one section function after another (:func:`markdown`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .._io import atomic_path
from ..errors import InvalidArgumentError
from ._format import num, pct
from .figures import FIGURES, OPTIONAL_FIGURES, write_figures

if TYPE_CHECKING:
    from .result import ValidationResult

__all__ = ["write_report", "markdown", "FIGURES", "OPTIONAL_FIGURES"]

#: The order the figures appear in ``report.md``.
FIGURE_ORDER = ("error_heatmap.png", "scatter.png", "convergence.png", "error_breakdown.png", "probes.png",
                "probe_levels.png", "validity.png", "reference.png", "probe.png")

_STATS_HEADER = ("| | points | median | mean | p90 | p95 | max | bias | noise alone | noise share |\n"
                 "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")

#: The parts of :class:`~shprobe.validation.result.Attribution` as the report names them.
_NAMES = {
    "reference_noise": "reference noise",
    "bake_noise": "bake Monte Carlo noise",
    "sh_truncation": "SH truncation",
    "bake_bias": "bake bias (bounce limit etc.)",
    "interpolation": "interpolation (remainder)",
}

_FIXES = {
    "sh_truncation": "raise the SH order (see the encodings table) or window the coefficients",
    "interpolation": "place probes closer together (see the spacing convergence) and add probes where the light "
                     "changes fastest (near emitters and shadow edges)",
    "bake_noise": "trace more rays per probe (see the rays convergence)",
    "bake_bias": "raise the bake's bounce limit (bake --bounces)",
    "reference_noise": "raise the reference's samples per point (--spp): the measurement, not the volume, is short",
}

_CAPTIONS = {
    "error_heatmap.png": "Reference render, probe render and the per-pixel relative error of their luminance "
                         "(colour bar clipped at 50%; the reference render's own noise is in the title).",
    "scatter.png": "Reference against probe irradiance at every query point (log-log; dashed: +/-20%).",
    "convergence.png": "Error against rays per probe (left) and probe spacing (right), with the noise floors.",
    "error_breakdown.png": "Error by distance to the nearest surface (left) and by SH encoding (right).",
    "probes.png": "Probe positions coloured by state over the scene's triangles (emitters in gold).",
    "probe_levels.png": "The adaptive volume's probes coloured by the finest octree level they serve; red rings: "
                        "stitched probes, which take their coarser neighbour's light so the blend has no seams.",
    "validity.png": "The render's view with every surface coloured by the probes it blends: green all valid, "
                    "yellow some relocated, red some invalid (shprobe.render validity mode).",
    "reference.png": "The reference render alone.",
    "probe.png": "The probe render alone (same exposure).",
}


def _sqrt(x):
    return None if x is None else math.sqrt(max(0.0, float(x)))


def _write_text(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


# --------------------------------------------------------------------------- table rows


def _stats_row(name: str, st) -> str:
    return (f"| {name} | {st.count} | {pct(st.median)} | {pct(st.mean)} | {pct(st.p90)} | {pct(st.p95)} | "
            f"{pct(st.max)} | {pct(st.bias)} | {pct(st.noise_mean_abs)} | {pct(st.noise_share, 0)} |")


def _short_cells(st) -> str:
    """``median | mean | p95 | bias`` of :class:`~shprobe.validation.stats.ErrorStats` as table cells."""
    return f"{pct(st.median)} | {pct(st.mean)} | {pct(st.p95)} | {pct(st.bias)}"


def _side_by_side(study: dict, columns: tuple[tuple[str, str], ...]) -> list[str]:
    """Rows of two volumes at the same points, by kind of point: ``columns`` is ``(key in study, label)`` each."""
    lines = ["| points | volume | count | median | mean | p95 | bias |", "|---|---|---:|---:|---:|---:|---:|"]
    for kind in ("all", "surface", "free"):
        for key, label in columns:
            st = study[key][kind]
            lines.append(f"| {kind} | {label} | {st.count} | {_short_cells(st)} |")
    return lines


# --------------------------------------------------------------------------- sections


def _fix(part: str, result) -> str:
    fix = _FIXES[part]
    if part == "interpolation" and result.settings["layout"] == "centres":
        fix += (", and put the outer probes just inside the walls rather than half a cell away (the default "
                "`--layout walls`)")
    return fix


def _ratio_words(ratio) -> str:
    """`` and a 2.00x lower median error`` (or higher) for the uniform median over this volume's."""
    if ratio is None:
        return ""
    if ratio >= 1.0:
        return f" and a {ratio:.2f}x lower median error"
    return f" and a {1.0 / ratio:.2f}x higher median error"


def _baseline_table(result) -> list[str]:
    """An adaptive volume beside the uniform default grid at the same points."""
    b = getattr(result, "baseline", None)
    if not b:
        return []
    lines = ["", "### Adaptive layout against the uniform default grid", "",
             f"The same query points and reference; the uniform default grid ({b['grid']}) baked with the same rays, "
             f"bounces and order. This volume has {b['probe_ratio']:.2f}x its probes"
             + _ratio_words(b["median_ratio"]) + ".", ""]
    lines += _side_by_side(b, (("uniform", f"uniform, {b['probe_count']} probes"),
                               ("volume", f"adaptive, {result.volume['probe_count']} probes")))
    if "leak" in b["uniform"]:
        lines += ["", "Leak into the dark rooms (of the lit rooms' irradiance): "
                      f"uniform {pct(b['uniform']['leak'], 2)}, adaptive {pct(b['volume']['leak'], 2)}."]
    return lines


def _fit_table(result) -> list[str]:
    """The unfitted and fitted volume side by side at the same points (``validate --fit``)."""
    f = getattr(result, "fit", None)
    if not f:
        return []
    sm = f["samples"]
    lines = ["", "### Fitted volume (least squares, `shprobe fit`)", "",
             f"The same query points and reference; the fit traced {sm['total']} samples of its own ({sm['surface']} "
             f"on surfaces, {sm['free']} free, {sm['rays_traced']} rays; {f['iterations']} CG iterations, "
             f"{f['fit_seconds']:.1f} s), from seed streams apart from the query points'.", ""]
    return lines + _side_by_side(f, (("unfitted", "unfitted"), ("fitted", "fitted")))


def _header(result, command: str | None) -> list[str]:
    vol = result.volume
    g = vol["grid"]
    lines = [f"# Probe volume validation: {result.scene}", ""]
    if result.settings.get("quick_sizes"):
        lines += ["> **Quick run** (small sizes, for tests): the figures are noisy; run without `--quick` for "
                  "numbers to quote.", ""]
    if g.get("layout") == "octree":
        where = f"an adaptive octree ({vol.get('layout', 'adaptive')}), SH order {vol['order']}, "
    else:
        where = (f"a {tuple(g['resolution'])} grid, spacing {', '.join(f'{v:.4g}' for v in g['spacing'])} m, "
                 f"SH order {vol['order']}, ")
    lines += [
        f"Volume: {vol['probe_count']} probes on {where}"
        f"{vol['rays_per_probe']} rays per probe, {vol['bounces']} bounces, layout "
        f"{result.settings['layout']} (when baked here); "
        f"{vol['states']['valid']} valid, {vol['states']['relocated']} relocated, {vol['states']['invalid']} invalid.",
        f"Query points: {result.points['surface']} on surfaces and {result.points['free']} in free space, "
        f"reference {result.points['spp']} paths per point (Embree path tracer). Relative error = "
        f"|E_probe - E_ref| / max(E_ref, {result.settings['eps']:g} x mean E_ref), in luminance unless stated.",
        "",
    ]
    if command:
        lines += ["Reproduce with:", "", "```", command, "```", ""]
    if result.failures:
        lines += ["## Failed studies", "", "These studies raised an error; their sections are missing:", ""]
        lines += [f"- **{f['study']}**: `{f['error']}`" for f in result.failures] + [""]
    return lines


def _headline(result) -> list[str]:
    order = result.volume["order"]
    lines = ["## Headline", "", "| target | measured | limit | result |", "|---|---:|---:|---|"]
    for c in result.checks:
        verdict = "pass" if c.passed else f"**miss** by {100.0 * (c.value - c.limit):.1f} points"
        lines.append(f"| {c.name} | {pct(c.value)} | {pct(c.limit, 0)} | {verdict} |")
    if result.truncation:
        t = result.truncation["encodings"].get(f"L{order}")
        if t is not None:
            lines.append(f"| SH truncation at probe centres, plain L{order} (reported) | median {pct(t.median)}, "
                         f"p95 {pct(t.p95)} | - | - |")
    lines.append("")
    if result.checks:
        lines.append(f"Targets: {result.checks[0].applies}.")
        lines.append("")
    return lines


def _irradiance_fix(result) -> list[str]:
    """Why the irradiance targets are missed: the largest part of the error, its fix and the best variants measured."""
    a = result.attribution
    known = {k: getattr(a, k) for k in _NAMES if getattr(a, k) is not None}
    if not known:
        return []
    top = max(known, key=known.get)
    lines = [f"- Irradiance: the largest part of the squared error is **{_NAMES[top]}** "
             f"({pct(a.share.get(top), 0)} of it; see 'Where the error comes from'). Fix: {_fix(top, result)}."]
    best_enc = min(result.encodings or [], key=lambda e: e["stats"].p95, default=None)
    if best_enc is not None:
        lines.append(f"  The best encoding measured here is {best_enc['name']} (median "
                     f"{pct(best_enc['stats'].median)}, p95 {pct(best_enc['stats'].p95)}).")
    if result.convergence and result.convergence["spacing"]:
        fine = min(result.convergence["spacing"], key=lambda r: r["spacing"])
        lines.append(f"  The finest spacing measured ({fine['spacing']:.3g} m, {fine['probes']} probes) "
                     f"gives median {pct(fine['stats'].median)}, p95 {pct(fine['stats'].p95)}.")
    return lines


def _glossy_fix(result) -> str:
    """Why the glossy targets are missed: the SH order and the probes' parallax, told apart by the local probes."""
    order = result.volume["order"]
    text = ("- Glossy: two things add up. Order-"
            f"{order} radiance holds no lobe narrower than about 1/{order + 1} of the "
            "sphere (and the split sum also treats the lobe as if n = v = r); and the probes see the scene "
            "from their own positions, not the shaded point's (parallax: in a room the reflected surfaces "
            "are close).")
    local = [r for r in result.glossy if r["source"].startswith("local") and r["roughness"] >= 0.5]
    if local:
        best = min(local, key=lambda r: r["stats"].mean)
        text += (f" With a perfect probe at every shading point (the reference's own SH there) the best "
                 f"mean error at roughness >= 0.5 is {pct(best['stats'].mean)} ({best['source']}, "
                 f"{best['model']}, roughness {best['roughness']:g}), so the approximation itself "
                 f"{'already misses' if best['stats'].mean > 0.10 else 'meets'} the 10% target; the rest is "
                 "the probes' placement.")
    return text + (" Fix: higher SH orders for the glossy term and local reflection probes (parallax-corrected) "
                   "or screen-space reflections for glossy surfaces.")


def _missed_targets(result) -> list[str]:
    missed = [c.name for c in result.checks if not c.passed]
    if not missed:
        return []
    lines = ["### Why the missed targets are missed, and the fix", ""]
    if any(name.startswith("irradiance") for name in missed):
        lines += _irradiance_fix(result)
    if any(name.startswith("glossy") for name in missed):
        lines.append(_glossy_fix(result))
    if any(name.startswith("leak") for name in missed):
        lines.append("- Leak: probes on the lit side of the wall are blended into the dark room. Fix: keep the "
                     "visibility (Chebyshev) and back-face weights on, and place probes so no cell straddles "
                     "the wall (spacing below the wall thickness near it, or a grid aligned to the wall).")
    return lines + [""]


def _irradiance_tables(result) -> list[str]:
    lines = ["## Irradiance error", "", _STATS_HEADER]
    ch = result.irradiance
    for name, st in (("luminance", ch.luminance), ("red", ch.r), ("green", ch.g), ("blue", ch.b)):
        lines.append(_stats_row(name, st))
    lines += ["", "*noise alone*: the mean |error| the reference's own noise would give if the volume were exact; "
              "*noise share*: the share of the mean squared error that the reference's noise explains.", "",
              "### By kind of point", "", _STATS_HEADER]
    lines += [_stats_row(k, st) for k, st in result.by_kind.items()]
    lines += _baseline_table(result)
    lines += _fit_table(result)
    lines += ["", "### By distance to the nearest surface (in smallest probe spacings)", "", _STATS_HEADER]
    for b in result.by_distance:
        hi = "inf" if b["hi"] is None or not math.isfinite(b["hi"]) else f"{b['hi']:g}"
        lines.append(_stats_row(f"[{b['lo']:g}, {hi})", b["stats"]))
    lines += ["", "### By validity of the eight blended probes", "", _STATS_HEADER]
    lines += [_stats_row(k.replace("_", " "), st) for k, st in result.by_validity.items()]
    return lines


def _attribution_section(result) -> list[str]:
    a = result.attribution
    lines = ["", "## Where the error comes from", "",
             "Mean squared relative error (luminance) split by cause. Reference and bake noise are measured at the "
             "query points; SH truncation and bake bias at a sample of probe centres (noise removed); "
             "interpolation is what remains of the total.", "",
             "| part | mean squared | share | rms (relative error) |", "|---|---:|---:|---:|",
             f"| total | {num(a.total)} | 100% | {pct(math.sqrt(a.total))} |"]
    for k, name in _NAMES.items():
        lines.append(f"| {name} | {num(getattr(a, k))} | {pct(a.share.get(k), 0)} | {pct(a.rms.get(k))} |")
    lines += ["", f"Bake noise: measured by a rebake with another seed {pct(_sqrt(a.bake_noise_measured))} rms; "
              f"propagated from the volume's standard errors {pct(_sqrt(a.bake_noise_propagated))} rms (coefficients "
              "taken as independent, so it can differ). The table uses the measured value when there is one.", ""]
    t = result.truncation
    if t:
        lines += [f"### At probe centres ({t['probes']} probes x {t['normals']} normals, reference "
                  f"{t['spp']} paths per normal, SH from {t['probe_sh_spp']} paths per probe)", "",
                  "SH truncation: the irradiance of the reference's own SH projection against the reference "
                  "irradiance. Bake: the volume's coefficients against the reference's at the same order.", "",
                  _STATS_HEADER]
        lines += [_stats_row(f"truncation {name}", st) for name, st in t["encodings"].items()]
        lines += [_stats_row(f"bake (L{t['order']})", t["bake"]), ""]
    return lines


def _leak_section(result) -> list[str]:
    lk = result.leak
    if not lk:
        return []
    return ["## Light leak", "",
            f"Dark room {lk['dark_room']}, lit room {lk['lit_room']} ({lk['dark_points']} / {lk['lit_points']} "
            "points; each dark point's excess is taken over its own lit room's mean).", "",
            "| quantity | value |", "|---|---:|",
            f"| mean E_ref, lit room | {num(lk['lit_mean_ref'])} W/m^2 |",
            f"| mean E_ref, dark room | {num(lk['dark_mean_ref'])} W/m^2 "
            f"({pct(lk['dark_mean_ref'] / lk['lit_mean_ref'], 2)} of the lit room) |",
            f"| mean E_probe, dark room | {num(lk['dark_mean_probe'])} W/m^2 |",
            f"| **leak** (mean E_probe - E_ref in the dark room) / lit mean | **{pct(lk['leak'], 2)}** "
            f"(+/- {pct(lk['leak_stderr'], 2)} reference noise) |",
            f"| p95 of the per-point excess / lit mean | {pct(lk['leak_p95'], 2)} |", "",
            _STATS_HEADER, _stats_row("dark room", lk["dark_stats"]), _stats_row("lit room", lk["lit_stats"]), ""]


def _glossy_section(result) -> list[str]:
    if not result.glossy:
        return []
    lines = ["## Glossy (every glossy model against the reference GGX)", "",
             "A metal of reflectance (0.9, 0.9, 0.9), cosine-distributed view directions, at "
             f"{result.glossy[0]['stats'].count} surface points.", "", _STATS_HEADER]
    lines += [_stats_row(f"roughness {row['roughness']:g}, {row['model']}, {row['source']}", row["stats"])
              for row in result.glossy]
    return lines + ["", "*volume*: shaded from the probe volume; *local SH Ln*: the same shading from the "
                    "reference's own order-n SH at each shading point (a perfect probe there; *lanczos*: windowed), "
                    "which separates the glossy model's and the SH order's error (local) from what the probes' "
                    "placement and blending add (volume).", ""]


def _encoding_sections(result) -> list[str]:
    lines: list[str] = []
    if result.encodings:
        lines += ["## Encodings on the same probes", "",
                  "One bake at order 4, truncated to each order (and Lanczos-windowed), queried at the same points.",
                  "", _STATS_HEADER]
        lines += [_stats_row(e["name"], e["stats"]) for e in result.encodings] + [""]
    if result.storage:
        lines += ["## Encodings at their storage", "",
                  "The same order-4 bake, each probe stored in one irradiance encoding (derived from its SH); the "
                  "query decodes the eight corner probes and blends their irradiance.", "",
                  "| encoding | floats per probe | median | mean | p95 | bias | encode (s) |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        lines += [f"| {e['name']} | {e['floats']} | {_short_cells(e['stats'])} | {e['encode_seconds']:.1f} |"
                  for e in result.storage] + [""]
    return lines


def _convergence_section(result) -> list[str]:
    conv = result.convergence
    if not conv:
        return []
    lines = ["## Convergence", "", "| bake | probes | median | mean | p95 | bias | bake noise (rms) |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    lines += [f"| {r['rays']} rays per probe | {r['probes']} | {_short_cells(r['stats'])} | "
              f"{pct(r['bake_noise_rms'])} |" for r in conv["rays"]]
    lines += [f"| spacing {r['spacing']:.3g} m (1/{1 / r['fraction']:.3g} of the scene) | {r['probes']} | "
              f"{_short_cells(r['stats'])} | {pct(r['bake_noise_rms'])} |" for r in conv["spacing"]]
    return lines + [""]


def _figures_section(result, files: list[str]) -> list[str]:
    lines = ["## Figures", ""]
    for f in files:
        if f.endswith(".png"):
            lines += [f"![{f}]({f})", "", _CAPTIONS.get(f, ""), ""]
    if result.images:
        st = result.images["pixel_stats"]
        lines += [f"Render comparison ({result.images['width']}x{result.images['height']}, "
                  f"{result.images['spp']} spp reference): per-pixel luminance error median {pct(st.median)}, "
                  f"p95 {pct(st.p95)}; the reference's noise alone gives {pct(st.noise_mean_abs)} on average.", ""]
    return lines


def _closing(result) -> list[str]:
    lines = ["## Warnings", ""] + [f"- {w}" for w in result.warnings] + [""] if result.warnings else []
    lines += ["## Timings (seconds)", "", "| stage | s |", "|---|---:|"]
    return lines + [f"| {k} | {v:.1f} |" for k, v in result.timings.items()] + [""]


def markdown(result: ValidationResult, files: list[str], command: str | None = None) -> str:
    """The text of ``report.md`` for ``result``, showing the figures ``files`` (names, in order) and the
    ``command`` that reproduces it."""
    lines = _header(result, command) + _headline(result) + _missed_targets(result) + _irradiance_tables(result)
    lines += _attribution_section(result) + _leak_section(result) + _glossy_section(result)
    lines += _encoding_sections(result) + _convergence_section(result) + _figures_section(result, files)
    return "\n".join(lines + _closing(result))


def write_report(result: ValidationResult, directory: str | os.PathLike, *, command: str | None = None) -> list[Path]:
    """Write the report of ``result`` (a :class:`~shprobe.validation.result.ValidationResult` from
    :func:`~shprobe.validation.validate`) into ``directory``; returns the paths written."""
    data = getattr(result, "data", None)
    if data is None:
        raise InvalidArgumentError("result", "holds no arrays (data); pass what validate() returned")
    out = Path(directory)
    if out.exists() and not out.is_dir():
        raise InvalidArgumentError("report", f"{out} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)
    files = write_figures(result, data, out)
    shown = [f for f in FIGURE_ORDER if f in files]
    _write_text(out / "metrics.json", result.to_json() + "\n")
    _write_text(out / "report.md", markdown(result, shown, command))
    return [out / f for f in ["report.md", "metrics.json", *files]]
