"""Taking a baked volume to an engine: exporters for engine formats, and imports of what can be read back.

:func:`export` writes a :class:`~shprobe.volume.ProbeVolume` in one of the :class:`ExportFormat` s, its
coefficients first converted with :mod:`shprobe.convert` into the target's own convention (frame, kind,
phase, pre-scaling; every format's source is cited in its writer's docstring):

============== ======================================================== ===================
format         what is written                                          probes
============== ======================================================== ===================
``threejs``    ``LightProbe`` JSON (``ObjectLoader``)                   all, or one at a point
``gltf-ibl``   an ``EXT_lights_image_based`` light (JSON fragment)      one at a point
``filament``   ``sh.txt`` as ``cmgen --sh-shader`` prints it            one at a point
``godot``      ``LightmapGIData`` ``probe_data`` (JSON)                 all, with tetrahedra
``unity-probes`` positions and ``SphericalHarmonicsL2`` arrays (JSON)   all
``unity-apv``  APV L0/L1 (and L2) textures + JSON header                a regular lattice
``ddgi``       octahedral irradiance / distance atlases (EXR) + header  the uniform grid
``texture3d``  a texture per coefficient + JSON sidecar                 a regular lattice
============== ======================================================== ===================

Formats of 9 coefficients refuse a volume of higher order unless :attr:`ExportOptions.truncate`;
lower orders are padded with zeros. Per-probe formats take the probes where they were baked
(``volume.positions()``); texture formats take the lattice, resampling an adaptive volume onto the
lattice of its finest leaves. A multi-file format writes its textures beside ``path`` as
``<stem>.<part>.<ext>`` and ``path`` itself (the header) last, every file through a temporary file
renamed only when all are written. :func:`import_threejs` and :func:`import_texture3d` read those two
formats back.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InvalidArgumentError
from ..volume import ProbeVolume
from .._arrays import as_enum
from ._common import ApvBands, DdgiEncoding, ExportFormat, ExportOptions, ImportedProbes, TextureEncoding
from .probes import import_threejs, write_filament, write_gltf_ibl, write_godot, write_threejs, write_unity_probes
from .textures import import_texture3d, write_ddgi, write_texture3d, write_unity_apv

__all__ = ["export", "ExportFormat", "ExportOptions", "ApvBands", "TextureEncoding", "DdgiEncoding",
           "ImportedProbes", "import_threejs", "import_texture3d"]

_WRITERS = {
    ExportFormat.THREEJS: write_threejs,
    ExportFormat.GLTF_IBL: write_gltf_ibl,
    ExportFormat.FILAMENT: write_filament,
    ExportFormat.GODOT: write_godot,
    ExportFormat.UNITY_PROBES: write_unity_probes,
    ExportFormat.UNITY_APV: write_unity_apv,
    ExportFormat.DDGI: write_ddgi,
    ExportFormat.TEXTURE3D: write_texture3d,
}


def export(volume: ProbeVolume | str | os.PathLike, path: str | os.PathLike, format: ExportFormat | str,
           options: ExportOptions | None = None) -> list[Path]:
    """Write ``volume`` (a :class:`~shprobe.volume.ProbeVolume` or a volume file) to ``path`` in ``format``
    (an :class:`ExportFormat` or its name); returns the files written, ``path`` first."""
    fmt = as_enum(ExportFormat, format, "format")
    if options is None:
        options = ExportOptions()
    if not isinstance(options, ExportOptions):
        raise InvalidArgumentError("options", f"must be ExportOptions, got {type(options).__name__}")
    if isinstance(volume, (str, os.PathLike)):
        volume = ProbeVolume.load(volume)
    if not isinstance(volume, ProbeVolume):
        raise InvalidArgumentError("volume", f"must be a ProbeVolume or a volume file, got {type(volume).__name__}")
    return _WRITERS[fmt](volume, Path(path), options)
