"""What a validation returns: :class:`ValidationResult` (plain numbers, JSON via ``to_dict``), the arrays behind
it (:class:`ValidationData`), the error's split by cause (:class:`Attribution`) and the accuracy targets
(:class:`Check`)."""

from __future__ import annotations

import dataclasses
import importlib.resources
import json
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..adaptive import AdaptiveGrid
from ..scene import Scene
from ..volume import ProbeVolume, scene_name
from ._json import jsonable
from ..points import QueryPoints
from .stats import ChannelStats, ErrorStats

__all__ = ["Attribution", "Check", "ValidationResult", "ValidationData", "accuracy_checks", "full_run_figures"]


@dataclass
class Attribution:
    """Mean squared relative irradiance error (luminance) split by cause; ``share`` = part / total."""

    total: float
    """Mean squared relative error at the query points."""
    reference_noise: float
    """The reference's noise at the query points."""
    bake_noise: float
    """The bake's Monte Carlo noise at the query points: ``bake_noise_measured`` when there is one,
    else ``bake_noise_propagated``."""
    bake_noise_propagated: float
    """From the volume's ``standard_error`` through the blend and the irradiance transfer
    (coefficients taken as independent)."""
    bake_noise_measured: float | None
    """Half the mean squared relative difference of the volume and a rebake with another seed."""
    sh_truncation: float | None
    """SH truncation at the volume's order, measured at probe centres (noise removed)."""
    bake_bias: float | None
    """The bake's error beyond its noise at probe centres (e.g. the bounce limit)."""
    sh_truncation_at_centres: float | None
    """The truncation as measured at the centres, before any scaling to fit the total."""
    bake_bias_at_centres: float | None
    """The bake bias as measured at the centres, before any scaling to fit the total."""
    interpolation: float
    """What remains: blending between probes (and everything not measured above), at least 0."""
    share: dict = field(default_factory=dict)
    """Each part divided by ``total``."""
    rms: dict = field(default_factory=dict)
    """Square root of each part: a relative error."""


@dataclass
class Check:
    """One accuracy target."""

    name: str
    value: float
    limit: float
    passed: bool
    applies: str
    """When the target applies (e.g. which scene and bake)."""


@dataclass
class ValidationResult:
    """Everything :func:`~shprobe.validation.validate` measured (JSON via :meth:`to_dict`)."""

    scene: str
    scene_fingerprint: str
    volume: dict
    """Grid, order, settings and probe states of the validated volume."""
    settings: dict
    points: dict
    """Counts of query points by kind."""
    irradiance: ChannelStats
    by_kind: dict
    """``"surface"`` / ``"free"``: luminance :class:`ErrorStats`."""
    by_distance: list
    """Bins of distance to the nearest surface (in smallest spacings): ``{lo, hi, stats}``."""
    by_validity: dict
    """``"all_valid"`` / ``"some_relocated"`` / ``"some_invalid"`` (of the blended probes): luminance stats."""
    bake_noise: ErrorStats
    """Relative bake standard error at the query points, as if it were the error (its ``rms``)."""
    attribution: Attribution
    truncation: dict | None = None
    """Probe-centre study: per encoding (``"L1"``, ``"L2"``, ``"L2 windowed"``, ...), luminance stats of the
    reference SH irradiance against the reference irradiance; ``"bake"``: the volume's own SH against the
    reference's at its order."""
    leak: dict | None = None
    glossy: list | None = None
    """``{roughness, model, source, stats (luminance)}`` per roughness, variant and source (``"volume"``, or
    ``"local SH L2"``/``"local SH L4"``: the reference's SH at each shading point)."""
    convergence: dict | None = None
    """``"rays"`` and ``"spacing"``: lists of ``{rays or spacing, probes, stats, bake_noise_rms}``."""
    encodings: list | None = None
    """``{name, order, window, stats}`` of one order-4 bake cut into encodings."""
    storage: list | None = None
    """``{name, kind, floats, stats (luminance), encode_seconds}`` per encoding of
    :data:`~shprobe.validation.settings.STORAGE_ENCODINGS` that the bake's order allows: the per-probe encodings
    of one order-4 bake, queried at the query points."""
    images: dict | None = None
    """Summary of the render comparison (per-pixel relative error)."""
    checks: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    """Seconds per stage."""
    warnings: list = field(default_factory=list)
    failures: list = field(default_factory=list)
    """``{study, error}`` of each optional study that raised (its result is then None)."""
    baseline: dict | None = None
    """An adaptive volume against the uniform default grid at the same points
    (:func:`~shprobe.validation.studies.baseline_study`)."""
    fit: dict | None = None
    """With ``settings.fit``: ``{"unfitted", "fitted"}``, each ``{"all", "surface", "free"}`` luminance
    :class:`ErrorStats` at the same query points, plus the fit's samples, iterations and seconds."""

    def to_dict(self) -> dict:
        """Plain JSON-compatible values (``NaN``/``inf`` become None)."""
        return jsonable({f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=1, sort_keys=False, allow_nan=False)


@dataclass
class ValidationData:
    """The arrays behind a :class:`ValidationResult` (what the report plots); not serialised."""

    scene: Any
    volume: ProbeVolume
    query: QueryPoints
    e_ref: np.ndarray
    """``[N, 3]`` reference irradiance at the query points, W/m^2."""
    e_ref_stderr: np.ndarray
    e_probe: np.ndarray
    """``[N, 3]`` the volume's irradiance there."""
    bake_stderr: np.ndarray
    reference_image: np.ndarray | None = None
    """``[height, width, 3]`` the reference render."""
    reference_image_stderr: np.ndarray | None = None
    probe_image: np.ndarray | None = None
    validity_image: np.ndarray | None = None
    """Surfaces coloured by the states of the probes they blend (:class:`shprobe.render.RenderMode` VALIDITY)."""
    camera: Any = None
    fitted_volume: ProbeVolume | None = None
    """With ``settings.fit``: the fitted volume, and its irradiance ``[N, 3]`` at the query points."""
    e_fitted: np.ndarray | None = None


def full_run_figures(scene_name: str) -> dict | None:
    """The headline of the latest full run of ``shprobe validate SCENE`` at the defaults for a built-in scene
    (``median``, ``p95``, ``layout``, ``probe_count``: package data written from docs/accuracy's metrics), or None."""
    try:
        table = json.loads(importlib.resources.files("shprobe").joinpath("data/full_runs.json").read_text())
    except (OSError, ValueError):
        return None
    return table.get("scenes", {}).get(scene_name)


def _bake_words(scene: Scene, volume: ProbeVolume, rays: int) -> str:
    """``cornell_box, spacing 1/8 of the scene, 1024 rays per probe, order 2``: the bake a check measured."""
    if isinstance(volume.grid, AdaptiveGrid):
        return f"{scene_name(scene)}, {volume.grid.describe()}, {rays} rays per probe, order {volume.order}"
    lo, hi = scene.bounds
    frac = float(np.max(volume.grid.spacing)) / float(np.max(hi - lo))
    return (f"{scene_name(scene)}, spacing 1/{1.0 / frac:.3g} of the scene, {rays} rays per probe, "
            f"order {volume.order}")


def accuracy_checks(scene: Scene, volume: ProbeVolume, total: ChannelStats, leak: dict | None, glossy: list | None,
                    rays: int, baseline: dict | None = None) -> list[Check]:
    """The accuracy targets a result is held to: irradiance median and p95, the leak (two-room scenes), glossy
    at roughness >= 0.5 and the adaptive layout against the uniform default grid."""
    bake = _bake_words(scene, volume, rays)
    target = "target set for cornell_box, spacing 1/8, 1024 rays; here: " + bake
    lum = total.luminance
    out = [
        Check("irradiance median relative error", lum.median, 0.05, bool(lum.median <= 0.05), target),
        Check("irradiance p95 relative error", lum.p95, 0.20, bool(lum.p95 <= 0.20), target),
    ]
    if leak is not None:
        out.append(Check("leak into the dark room (fraction of the lit room's irradiance)", leak["leak"], 0.01,
                         bool(leak["leak"] <= 0.01), "two-room scenes; here: " + bake))
    for row in glossy or []:
        if row["roughness"] >= 0.5 and row["source"] == "volume":
            st = row["stats"]
            out.append(Check(f"glossy mean relative error, roughness {row['roughness']:g}, {row['model']}",
                             st.mean, 0.10, bool(st.mean <= 0.10), "roughness >= 0.5; here: " + bake))
    if baseline is not None and baseline["median_ratio"] is not None:
        # as a share: the adaptive median over the uniform default's, at most 1/2 at no more than twice its probes
        share = 1.0 / baseline["median_ratio"]
        out.append(Check("adaptive median error as a share of the uniform default grid's", share, 0.5,
                         bool(share <= 0.5 and baseline["probe_ratio"] <= 2.0),
                         f"adaptive layout, at most 2x the uniform default's {baseline['probe_count']} probes "
                         f"(here {baseline['probe_ratio']:.2f}x); here: " + bake))
    return out
