"""The reference render against the probe volume's render of the same view."""

from __future__ import annotations

import numpy as np

from ... import conventions as cv
from ... import reference
from ...camera import default_camera
from ...render import render
from ..stats import error_stats, luminance_stderr
from .context import StudyContext

__all__ = ["image_study"]


def image_study(ctx: StudyContext) -> tuple[dict, dict]:
    """The per-pixel luminance error of the volume's diffuse render (emission + albedo / pi x E_probe: the
    reference's transport is Lambertian only) against the Embree render of the default view:
    ``(summary, images)``, ``images`` the :class:`~shprobe.validation.ValidationData` fields (renders
    ``[height, width, 3]``, the camera)."""
    s = ctx.settings
    camera = default_camera(ctx.scene, s.image_size)
    est = reference.render(ctx.prepared, camera, spp=s.image_spp, seed=s.seed + 300, progress=False)
    probe_img = np.asarray(render(ctx.scene, ctx.volume, camera, mode="diffuse", supersample=s.image_supersample,
                                  **ctx.blend()), np.float64)
    validity_img = np.asarray(render(ctx.scene, ctx.volume, camera, mode="validity", **ctx.blend()), np.float64)
    images = dict(reference_image=est.mean, reference_image_stderr=est.stderr, probe_image=probe_img,
                  validity_image=validity_img, camera=camera)
    lr, lp = cv.luminance(est.mean).reshape(-1), cv.luminance(probe_img).reshape(-1)
    st = error_stats(lp, lr, luminance_stderr(est.stderr).reshape(-1), eps=s.eps)
    summary = {"width": camera.width, "height": camera.height, "spp": s.image_spp, "eye": list(camera.eye),
               "target": list(camera.target), "fov_y": camera.fov_y, "pixel_stats": st}
    return summary, images
