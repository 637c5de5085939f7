"""The validation report's figures (matplotlib), each written atomically as a PNG.

``reference.png``, ``probe.png``, ``error_heatmap.png`` and ``validity.png`` compare the renders;
``scatter.png`` plots E_ref against E_probe at the query points; ``convergence.png`` the error against
rays per probe and probe spacing; ``probes.png`` and ``probe_levels.png`` show where the probes are;
``error_breakdown.png`` the error by distance to the nearest surface and by encoding.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import conventions as cv
from .._io import atomic_path
from ..adaptive import AdaptiveGrid
from ..imageio import tonemap, write_png
from ..volume import ProbeState
from ._format import pct

if TYPE_CHECKING:
    from .result import ValidationData, ValidationResult

__all__ = ["FIGURES", "OPTIONAL_FIGURES", "HEATMAP_MAX", "write_figures"]

FIGURES = ("reference.png", "probe.png", "error_heatmap.png", "scatter.png", "convergence.png", "probes.png",
           "validity.png", "error_breakdown.png")
#: Figures written only for some volumes (``probe_levels.png``: adaptive ones).
OPTIONAL_FIGURES = ("probe_levels.png",)

#: Colour-bar ceiling of the error heatmap (relative error).
HEATMAP_MAX = 0.5


def _pyplot():
    # imported on the first figure, not with shprobe: pyplot takes a second to load
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    plt = _pyplot()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)


# --------------------------------------------------------------------------- figures


def _fig_renders(result, data, out: Path) -> list[str]:
    if data.reference_image is None or data.probe_image is None:
        return []
    ref, probe = data.reference_image, data.probe_image
    # one exposure for both, from the reference's mean luminance
    mean = float(np.mean(cv.luminance(ref)))
    exposure = math.log2(0.18 / mean) if mean > 0 else 0.0
    write_png(out / "reference.png", ref, exposure=exposure)
    write_png(out / "probe.png", probe, exposure=exposure)
    written = ["reference.png", "probe.png"]
    if data.validity_image is not None:
        write_png(out / "validity.png", data.validity_image, operator="clamp")
        written.append("validity.png")

    plt = _pyplot()
    lr, lp = cv.luminance(ref), cv.luminance(probe)
    eps = float(result.settings["eps"])
    den = np.maximum(lr, eps * float(lr.mean()))
    den = np.where(den > 0, den, 1.0)
    rel = np.abs(lp - lr) / den
    noise = cv.luminance(data.reference_image_stderr) / den if data.reference_image_stderr is not None else None
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.6), gridspec_kw={"width_ratios": [1, 1, 1.12]})
    axes[0].imshow(tonemap(ref, exposure=exposure))
    axes[0].set_title(f"reference (Embree, {result.images['spp']} spp)")
    axes[1].imshow(tonemap(probe, exposure=exposure))
    axes[1].set_title("probe volume (shprobe.render, diffuse mode)")
    im = axes[2].imshow(rel, cmap="inferno", vmin=0.0, vmax=HEATMAP_MAX)
    st = result.images["pixel_stats"]
    title = f"|probe - reference| / reference: median {pct(st.median)}"
    if noise is not None:
        title += f"\n(reference noise alone: median {pct(float(np.median(noise)))})"
    axes[2].set_title(title, fontsize=9)
    cb = fig.colorbar(im, ax=axes[2], fraction=0.046, pad=0.04)
    cb.set_label(f"relative error (clipped at {HEATMAP_MAX:.0%})")
    cb.ax.yaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:.0%}"))
    for a in axes:
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle(f"{result.scene}: renders and their per-pixel luminance error")
    _save(fig, out / "error_heatmap.png")
    return written + ["error_heatmap.png"]


def _fig_scatter(result, data, out: Path) -> list[str]:
    plt = _pyplot()
    lr, lp = cv.luminance(data.e_ref), cv.luminance(data.e_probe)
    surf = data.query.on_surface
    fig, ax = plt.subplots(figsize=(6.2, 5.6))
    pos = lr > 0
    lo = float(np.percentile(lr[pos], 0.5)) * 0.5 if pos.any() else 1e-3
    hi = float(max(lr.max(), lp.max())) * 1.5
    ax.scatter(lr[surf], np.maximum(lp[surf], lo), s=5, alpha=0.5, label=f"surface points ({int(surf.sum())})")
    ax.scatter(lr[~surf], np.maximum(lp[~surf], lo), s=5, alpha=0.5, color="tab:orange",
               label=f"free-space points ({int((~surf).sum())})")
    x = np.geomspace(lo, hi, 50)
    ax.plot(x, x, "k-", lw=1, label="E_probe = E_ref")
    ax.plot(x, 1.2 * x, "k--", lw=0.8, label="+/-20%")
    ax.plot(x, 0.8 * x, "k--", lw=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("reference irradiance E_ref (luminance, W/m^2)")
    ax.set_ylabel("probe irradiance E_probe (luminance, W/m^2)")
    st = result.irradiance.luminance
    ax.set_title(f"{result.scene}: median error {pct(st.median)}, p95 {pct(st.p95)}, bias {pct(st.bias)}",
                 fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(True, which="both", alpha=0.2)
    _save(fig, out / "scatter.png")
    return ["scatter.png"]


def _fig_convergence(result, out: Path) -> list[str]:
    conv = result.convergence
    if not conv or (not conv["rays"] and not conv["spacing"]):
        return []
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ref_noise = result.irradiance.luminance.noise_mean_abs

    def panel(ax, rows, xkey, xlabel, log2):
        xs = [r[xkey] for r in rows]
        for key, style, label in (("median", "o-", "median"), ("p95", "s-", "p95"), ("mean", "^-", "mean")):
            ax.plot(xs, [getattr(r["stats"], key) for r in rows], style, label=f"{label} |relative error|")
        ax.plot(xs, [math.sqrt(2 / math.pi) * r["bake_noise_rms"] for r in rows], "x:",
                label="expected |error| from bake noise (propagated)")
        ax.axhline(ref_noise, color="grey", ls="--", lw=1, label="expected |error| from reference noise")
        ax.axhline(0.05, color="tab:green", ls=":", lw=1, label="median target 5%")
        ax.axhline(0.20, color="tab:red", ls=":", lw=1, label="p95 target 20%")
        if log2:
            ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("relative irradiance error (luminance)")
        fmt = plt.FuncFormatter(lambda v, _: f"{v:.0%}" if v >= 0.01 else f"{v:.1%}")

        def minor(v, _):
            lead = v / 10.0 ** math.floor(math.log10(v)) if v > 0 else 0.0
            return fmt(v, _) if round(lead) in (2, 3, 5) and abs(lead - round(lead)) < 1e-6 else ""

        ax.yaxis.set_major_formatter(fmt)
        ax.yaxis.set_minor_formatter(plt.FuncFormatter(minor))
        ax.tick_params(axis="y", which="minor", labelsize=7)
        ax.grid(True, which="both", alpha=0.2)

    if conv["rays"]:
        panel(axes[0], conv["rays"], "rays", "rays per probe", True)
        g = result.volume["grid"]
        where = (f"spacing {g['spacing'][0]:.3g} m" if "spacing" in g else
                 f"adaptive, {result.volume['probe_count']} probes")
        axes[0].set_title(f"against rays per probe ({where})")
    if conv["spacing"]:
        rows = sorted(conv["spacing"], key=lambda r: -r["spacing"])
        panel(axes[1], rows, "spacing", "probe spacing (m), coarse to fine", False)
        axes[1].invert_xaxis()
        axes[1].set_title(f"against probe spacing ({result.volume['rays_per_probe']} rays per probe)")
        for r in rows:
            axes[1].annotate(f"{r['probes']} probes", (r["spacing"], r["stats"].median), fontsize=7,
                             textcoords="offset points", xytext=(3, -10))
    handles, labels = axes[0].get_legend_handles_labels() if conv["rays"] else axes[1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=4, fontsize=8, bbox_to_anchor=(0.5, 0.0))
    fig.suptitle(f"{result.scene}: convergence of the irradiance error")
    _save(fig, out / "convergence.png")
    return ["convergence.png"]


def _scene_views(scene, draw, *, legend_columns: int = 3):
    """A figure of two projections of ``scene`` (top (x, z) and front (x, y); its triangles drawn when there
    are at most 20000, emitters in gold), ``draw(ax, a, b)`` adding the points of axes ``a``, ``b`` to each,
    and one legend below: ``(fig, axes)``."""
    plt = _pyplot()
    from matplotlib.collections import PolyCollection  # after _pyplot, which chose the backend

    tri = scene.positions.astype(np.float64)[scene.indices]
    emissive = np.any(scene.triangle_emission > 0, axis=1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.4))
    for ax, (a, b), title in ((axes[0], (0, 2), "top view (x, z)"), (axes[1], (0, 1), "front view (x, y)")):
        if scene.triangle_count <= 20000:
            polys = tri[:, :, [a, b]]
            ax.add_collection(PolyCollection(polys[~emissive], facecolors="none", edgecolors="0.7", linewidths=0.4))
            if emissive.any():
                ax.add_collection(PolyCollection(polys[emissive], facecolors="gold", edgecolors="goldenrod",
                                                 linewidths=0.6, alpha=0.6))
        draw(ax, a, b)
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[a] + " (m)")
        ax.set_ylabel("xyz"[b] + " (m)")
        ax.set_title(title)
        ax.autoscale_view()
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper center", ncol=min(legend_columns, max(1, len(labels))), fontsize=9,
               bbox_to_anchor=(0.5, 0.02))
    return fig, axes


def _fig_probes(result, data, out: Path) -> list[str]:
    vol = data.volume
    pos = vol.positions()
    colours = {ProbeState.VALID: ("tab:green", "valid"), ProbeState.RELOCATED: ("tab:orange", "relocated"),
               ProbeState.INVALID: ("tab:red", "invalid (dilated)")}

    def draw(ax, a, b):
        for state, (colour, label) in colours.items():
            m = vol.state == state
            if m.any():
                ax.scatter(pos[m, a], pos[m, b], s=10 if m.sum() < 3000 else 2, color=colour,
                           label=f"{label}: {int(m.sum())}", zorder=3)

    fig, _ = _scene_views(data.scene, draw)
    states = result.volume["states"]
    fig.suptitle(f"{result.scene}: {vol.grid.describe()}, "
                 f"{states['relocated']} relocated, {states['invalid']} invalid (projections overlap)")
    _save(fig, out / "probes.png")
    return ["probes.png"]


def _fig_levels(result, data, out: Path) -> list[str]:
    """An adaptive volume's probes by octree level over the scene: top and front views."""
    grid = data.volume.grid
    if not isinstance(grid, AdaptiveGrid):
        return []
    pos, level = data.volume.positions(), grid.probe_level
    cmap = _pyplot().get_cmap("viridis", max(2, grid.level_count))
    spacing = grid.level_spacing.max(axis=1)
    hang = np.zeros(grid.probe_count, bool)
    hang[grid.hanging] = True

    def draw(ax, a, b):
        for lv in range(grid.level_count):
            m = level == lv
            if m.any():
                ax.scatter(pos[m, a], pos[m, b], s=14 if m.sum() < 3000 else 3, color=cmap(lv), zorder=3,
                           label=f"level {lv} ({spacing[lv]:.3g} m): {int(m.sum())}")
        if hang.any():
            ax.scatter(pos[hang, a], pos[hang, b], s=30, facecolors="none", edgecolors="tab:red", linewidths=0.6,
                       zorder=4, label=f"stitched: {int(hang.sum())}")

    fig, _ = _scene_views(data.scene, draw, legend_columns=4)
    fig.suptitle(f"{result.scene}: {grid.describe()} (a probe's level: its finest leaf; projections overlap)")
    _save(fig, out / "probe_levels.png")
    return ["probe_levels.png"]


def _fig_breakdown(result, out: Path) -> list[str]:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.3))
    bins = [b for b in result.by_distance if b["stats"].count > 0]
    labels = [f"[{b['lo']:g}, {'inf' if not math.isfinite(b['hi']) else format(b['hi'], 'g')})\nn={b['stats'].count}"
              for b in bins]
    x = np.arange(len(bins))
    for k, key in enumerate(("median", "p95")):
        axes[0].bar(x + (k - 0.5) * 0.38, [getattr(b["stats"], key) for b in bins], 0.38, label=key)
    axes[0].set_xticks(x, labels, fontsize=8)
    axes[0].set_xlabel("distance to the nearest surface (x smallest probe spacing)")
    axes[0].set_ylabel("relative error")
    axes[0].yaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:.0%}"))
    axes[0].set_title("error by distance to the nearest surface")
    axes[0].legend(fontsize=8)
    if result.encodings:
        enc = result.encodings
        x = np.arange(len(enc))
        for k, key in enumerate(("median", "p95")):
            axes[1].bar(x + (k - 0.5) * 0.38, [getattr(e["stats"], key) for e in enc], 0.38, label=key)
        axes[1].set_xticks(x, [e["name"] for e in enc], fontsize=8)
        axes[1].yaxis.set_major_formatter(plt.FuncFormatter(lambda v, _: f"{v:.0%}"))
        axes[1].set_title("error by encoding (one order-4 bake, cut and windowed)")
        axes[1].legend(fontsize=8)
    else:
        axes[1].axis("off")
    fig.suptitle(f"{result.scene}: where the irradiance error is")
    _save(fig, out / "error_breakdown.png")
    return ["error_breakdown.png"]


def write_figures(result: ValidationResult, data: ValidationData, out: Path) -> list[str]:
    """Every figure of ``result`` (its arrays ``data``) that applies, into the folder ``out``: the names written."""
    files: list[str] = []
    files += _fig_renders(result, data, out)
    files += _fig_scatter(result, data, out)
    files += _fig_convergence(result, out)
    files += _fig_breakdown(result, out)
    files += _fig_probes(result, data, out)
    files += _fig_levels(result, data, out)
    return files
