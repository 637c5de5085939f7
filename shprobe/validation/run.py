"""The validation run: :func:`validate` resolves its inputs, samples the query points, estimates the
reference there, queries the volume, runs each study in turn and assembles the
:class:`~shprobe.validation.result.ValidationResult`."""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from typing import Any, Callable, Iterator

from .. import reference
from ..adaptive import AdaptiveGrid
from ..camera import lit_and_dark_rooms
from ..errors import InvalidArgumentError
from ..scene import Scene
from ..scenes import resolve
from ..volume import ProbeVolume, scene_name, volume_scene_mismatch
from ..points import query_points
from .report import write_report
from .result import Attribution, ValidationData, ValidationResult, accuracy_checks
from .settings import ValidateSettings
from .studies import (IrradianceStudy, StudyContext, attribution_study, baseline_study, convergence_study,
                      encoding_study, fit_study, glossy_study, image_study, irradiance_study, measured_bake_noise,
                      probe_centre_study, probe_irradiance, room_leak, storage_study)
from .volumes import bake_irradiance_stderr, bake_volume, default_grid, volume_summary

__all__ = ["validate"]


class _Stages:
    """Progress messages, seconds per stage (each timed from the end of the one before) and failed studies."""

    def __init__(self, progress: Callable[[str], None] | None):
        self.say = progress or (lambda stage: None)
        self.timings: dict = {}
        self.failures: list = []
        self._clock = time.perf_counter()

    def lap(self, key: str) -> None:
        now = time.perf_counter()
        self.timings[key] = round(now - self._clock, 3)
        self._clock = now

    @contextlib.contextmanager
    def stage(self, label: str, key: str | None = None) -> Iterator[None]:
        """Announce ``label``, run the block and time it as ``key`` (default ``label``)."""
        self.say(label)
        yield
        self.lap(label if key is None else key)

    @contextlib.contextmanager
    def attempt(self, name: str) -> Iterator[None]:
        """One optional study: a failure is recorded (and reported) instead of losing the others."""
        self.say(name)
        try:
            yield
        except Exception as exc:  # noqa: BLE001 - any failure of one study, reported with its type
            message = str(exc).strip().splitlines()
            self.failures.append({"study": name,
                                  "error": f"{type(exc).__name__}: {message[0] if message else ''}"[:500]})
        self.lap(name)


def _scene(scene: Scene | str | os.PathLike) -> Scene:
    if isinstance(scene, str):
        scene = resolve(scene)
    if not isinstance(scene, Scene):
        raise InvalidArgumentError("scene", f"must be a shprobe Scene or a scene name/path, got {type(scene).__name__}")
    return scene


def _settings(settings: ValidateSettings | None, overrides: dict) -> ValidateSettings:
    s = settings if settings is not None else ValidateSettings()
    if not isinstance(s, ValidateSettings):
        raise InvalidArgumentError("settings", f"must be a ValidateSettings, got {type(s).__name__}")
    return s.with_overrides(**overrides)


def _given_volume(volume: ProbeVolume | str | os.PathLike, scene: Scene, fingerprint: str,
                  notes: list) -> ProbeVolume:
    """The volume to validate, loaded from a path, checked to belong to ``scene``."""
    if isinstance(volume, (str, bytes)) or hasattr(volume, "__fspath__"):
        volume = ProbeVolume.load(volume)
    if not isinstance(volume, ProbeVolume):
        raise InvalidArgumentError("volume", f"must be a ProbeVolume or a path, got {type(volume).__name__}")
    if not volume.scene_fingerprint:
        notes.append("the volume records no scene fingerprint; it is assumed to belong to this scene")
        warnings.warn(notes[-1], stacklevel=3)  # at validate()'s caller
    mismatch = volume_scene_mismatch(volume, scene, fingerprint)
    if mismatch is not None:
        raise InvalidArgumentError("volume", mismatch)
    return volume


def _volume_to_validate(volume: ProbeVolume | str | os.PathLike | None, scene: Scene, fingerprint: str,
                        s: ValidateSettings, device: Any, stages: _Stages,
                        notes: list) -> tuple[ProbeVolume, tuple[int, int]]:
    """The given volume (checked to belong to ``scene``) or a bake of it with ``s``; and its rays per probe
    and bounces, which the studies' further bakes take."""
    if volume is not None:
        volume = _given_volume(volume, scene, fingerprint, notes)
        return volume, (int(volume.sample_count.max()) if volume.probe_count else s.rays,
                        int(volume.settings.get("bounces", s.bounces)))
    grid = default_grid(scene, spacing=s.spacing, spacing_fraction=s.spacing_fraction, layout=s.layout,
                        placement=s.placement)
    with stages.stage("bake"):
        volume = bake_volume(scene, grid, rays=s.rays, order=s.order, bounces=s.bounces, seed=s.seed, device=device)
    return volume, (s.rays, s.bounces)


def _measure(scene: Scene, volume: ProbeVolume, s: ValidateSettings, device: Any, stages: _Stages,
             base: tuple[int, int]) -> StudyContext:
    """Query points, the reference there and the volume's irradiance: the context every study measures in."""
    prepared = reference.prepare(scene)
    with stages.stage("points"):
        query = query_points(scene, s.points, seed=s.seed, free_fraction=s.free_fraction,
                             surface_offset=s.surface_offset, volume=volume, probe_clearance=s.probe_clearance,
                             prepared=prepared)
    with stages.stage("reference irradiance", "reference"):
        ref = reference.irradiance(prepared, query.points, query.normals, spp=s.spp, seed=s.seed + 1, progress=False)
    with stages.stage("probe irradiance", "query"):
        e_probe = probe_irradiance(volume, query, device)
        bake_se = bake_irradiance_stderr(volume, query.points, query.normals)
    return StudyContext(scene=scene, prepared=prepared, volume=volume, query=query, e_ref=ref.mean,
                        e_ref_stderr=ref.stderr, e_probe=e_probe, settings=s, device=device, base_rays=base[0],
                        base_bounces=base[1], bake_stderr=bake_se)


def _attribution(ctx: StudyContext, irr: IrradianceStudy, stages: _Stages,
                 notes: list) -> tuple[Attribution, dict | None]:
    """Where the error comes from, and the probe-centre study it takes SH truncation and bake bias from."""
    truncation, centre_parts, bake_noise_measured = None, {}, None
    if ctx.settings.attribution:
        with stages.stage("probe centres", "probe_centres"):
            truncation, centre_parts = probe_centre_study(ctx)
        with stages.stage("bake noise (second seed)", "bake_noise"):
            bake_noise_measured = measured_bake_noise(ctx, irr.denominators)
    attribution, attribution_notes = attribution_study(irr, centre_parts, bake_noise_measured)
    notes += attribution_notes
    return attribution, truncation


def _optional_studies(ctx: StudyContext, stages: _Stages) -> tuple[dict, dict]:
    """The studies a failure of which is reported rather than raised: ``(result fields, render arrays)``."""
    s = ctx.settings
    studies = {"glossy": glossy_study, "convergence": convergence_study, "encodings": encoding_study,
               "storage": storage_study}
    out: dict = dict.fromkeys((*studies, "images"))
    renders: dict = {}
    for name, study in studies.items():
        if getattr(s, name):
            with stages.attempt(name):
                out[name] = study(ctx)
    if s.images:
        with stages.attempt("images"):
            out["images"], renders = image_study(ctx)
    return out, renders


def validate(
    scene: Scene | str | os.PathLike,
    *,
    volume: ProbeVolume | str | os.PathLike | None = None,
    settings: ValidateSettings | None = None,
    device: Any = "cpu",
    report: str | os.PathLike | None = None,
    progress: Callable[[str], None] | None = None,
    **overrides: Any,
) -> ValidationResult:
    """Validate ``volume`` (a :class:`~shprobe.volume.ProbeVolume` or ``.npz`` path; default: a bake
    of ``scene`` with ``settings``) against the Embree reference in ``scene``.

    ``settings``: a :class:`~shprobe.validation.settings.ValidateSettings` (keyword ``overrides``
    replace its fields, e.g. ``points=1000``). ``device``: the Warp device of the bakes and queries.
    ``report``: a directory to write ``report.md``, ``metrics.json`` and the figures into
    (:func:`~shprobe.validation.report.write_report`). ``progress`` is called with the name of each
    stage. A volume baked for another scene (scene fingerprints differ) raises
    :class:`~shprobe.errors.InvalidArgumentError`. Returns a :class:`ValidationResult`; the arrays
    behind it are on its ``data`` attribute (a :class:`ValidationData`).
    """
    scene = _scene(scene)
    s = _settings(settings, overrides)
    stages, notes = _Stages(progress), []
    fingerprint = scene.fingerprint()
    volume, base = _volume_to_validate(volume, scene, fingerprint, s, device, stages, notes)
    ctx = _measure(scene, volume, s, device, stages, base)

    baseline = fit = fitted = None
    if s.compare_uniform and isinstance(volume.grid, AdaptiveGrid):
        with stages.stage("uniform baseline", "uniform_baseline"):
            baseline = baseline_study(ctx)
    if s.fit:
        with stages.stage("fit"):
            fit, fitted = fit_study(ctx)
    irr = irradiance_study(ctx)
    attribution, truncation = _attribution(ctx, irr, stages, notes)
    leak = room_leak(ctx)
    if leak is None and lit_and_dark_rooms(scene):
        notes.append("the leak metric needs query points in both rooms of a pair; none had them")
    optional, renders = _optional_studies(ctx, stages)

    result = ValidationResult(
        scene=scene_name(scene), scene_fingerprint=fingerprint, volume=volume_summary(volume),
        settings=s.to_dict(), points=_point_counts(ctx), irradiance=irr.total, by_kind=irr.by_kind,
        by_distance=irr.by_distance, by_validity=irr.by_validity, bake_noise=irr.bake_noise,
        attribution=attribution, truncation=truncation, leak=leak, **optional,
        checks=accuracy_checks(scene, volume, irr.total, leak, optional["glossy"], ctx.base_rays, baseline),
        timings=stages.timings, warnings=notes, failures=stages.failures, fit=fit, baseline=baseline,
    )
    result.data = ValidationData(scene=scene, volume=volume, query=ctx.query, e_ref=ctx.e_ref,
                                 e_ref_stderr=ctx.e_ref_stderr, e_probe=ctx.e_probe, bake_stderr=ctx.bake_stderr,
                                 **renders)
    if fitted is not None:
        result.data.fitted_volume, result.data.e_fitted = fitted
    stages.timings["total"] = round(sum(stages.timings.values()), 3)
    if report is not None:
        stages.say("report")
        write_report(result, report)
    return result


def _point_counts(ctx: StudyContext) -> dict:
    on_surface = ctx.query.on_surface
    return {"total": ctx.query.count, "surface": int(on_surface.sum()), "free": int((~on_surface).sum()),
            "spp": ctx.settings.spp}
