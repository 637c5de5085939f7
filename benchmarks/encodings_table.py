"""The irradiance encodings on real HDRIs: the tables and the figure of docs/encodings.md.

    python -m benchmarks.encodings_table [--hdri DIR] [--out docs/encodings]

For every map of ``--hdri`` (default ``$SHPROBE_HDRI_DIR``, else ``../shared/hdri``) it measures,
over the 1000 normals of ``shprobe sh``:

* every :class:`shprobe.encodings.EncodingKind`: floats stored, mean and max of
  ``|E - E_ref| / mean(E_ref)`` in luminance, ``E_ref`` the cell-moment reference;
* the references themselves against the full map's texel-by-texel convolution (the box-downsampled
  copy ``shprobe sh`` used before, and the cell-moment one);
* ``l2+caps`` with 0..4 cap slots, and ways of taking the lights out that it does not use:
  texels removed (set to zero) or replaced by the local background with moment caps of the
  cluster's power, the residual windowed, caps not fitted, clusters not split;
* ``l2``, ``l4`` and ``l2+caps`` on synthetic maps of lights the HDRIs lack (:func:`synthetic_maps`).

Writes ``table.json`` and ``spheres.png`` (irradiance spheres, the reference beside each encoding)
under ``--out`` and prints the tables as markdown. Not part of the test suite (minutes on a CPU).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from shprobe import conventions as cv
from shprobe import encodings as enc
from shprobe import sh
from shprobe._io import atomic_path
from shprobe.envmap import box_downsample, brute_force_irradiance
from shprobe.imageio import read_exr, tonemap

REPO = Path(__file__).resolve().parent.parent
NORMALS = sh.fibonacci_sphere(enc.ERROR_NORMALS)
#: The maps and encodings of the figure.
FIGURE_MAPS = ("studio", "sunrise", "courtyard")
FIGURE_KINDS = ("l1", "zh3-lum", "l2", "l4", "l2+caps")


def full_irradiance(img: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """:func:`brute_force_irradiance` of the whole map ``[H, W, 3]``, a slice of texels at a time (float64)."""
    h, w = img.shape[:2]
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    power = img.reshape(-1, 3) * np.repeat(cv.latlong_texel_solid_angles(h, w), w)[:, None]
    out = np.zeros((normals.shape[0], 3))
    for s in range(0, dirs.shape[0], 65536):
        out += np.maximum(normals @ dirs[s:s + 65536].T, 0.0) @ power[s:s + 65536]
    return out


def _summary(e, e_ref) -> dict:
    err = enc.error_summary(e, e_ref)
    return {"mean": err["mean"], "max": err["max"]}


def references(img: np.ndarray, light: enc.Radiance, e_full: np.ndarray) -> dict:
    """The box-downsampled and the cell-moment references against the full map's convolution."""
    box = brute_force_irradiance(box_downsample(img, enc.REFERENCE_HEIGHT, enc.REFERENCE_WIDTH), NORMALS)
    moment = enc.reference_irradiance(light, NORMALS)
    return {"box_128x64": _summary(box, e_full), "cell_moment_128x64": _summary(moment, e_full)}


def _candidate_texels(img: np.ndarray, light: enc.Radiance) -> np.ndarray:
    """Flat texel index of each of ``light``'s candidates (they are the texels above the floor, row-major)."""
    lum = cv.luminance(img.reshape(-1, 3))
    return np.flatnonzero(lum > enc.CANDIDATE_FLOOR * light.mean_luminance)


def removed_texels(img: np.ndarray, light: enc.Radiance, *, background: bool,
                   window: sh.WindowKind = sh.WindowKind.NONE) -> enc.Encoding:
    """Clusters taken out of the map texel by texel, each stored as the moment cap of its power; the
    residual map (holes left at zero, or filled with the local background) projected to L2 and windowed."""
    opts = enc.CapOptions(split_clusters=False)
    texels = _candidate_texels(img, light)
    h, w = img.shape[:2]
    dirs = cv.latlong_texel_directions(h, w).reshape(-1, 3)
    rest = img.reshape(-1, 3).astype(np.float64).copy()
    quiet = cv.luminance(rest) <= opts.threshold * light.mean_luminance
    slots = np.zeros((enc.MAX_CAPS, 6))
    for i, members in enumerate(enc.find_clusters(light, opts)):
        axis, half = enc.moment_cap(light, members, opts)
        where = texels[members]
        fill = np.zeros(3)
        if background:  # the median of the quiet texels about the cluster
            near = quiet & (dirs @ axis >= math.cos(opts.cluster_radius))
            fill = np.median(rest[near], axis=0) if near.any() else fill
        power = light.candidate_weights[members] @ (light.candidate_values[members] - fill)
        rest[where] = fill
        slots[i] = [*cv.octahedral_encode(axis), half, *(power / (2.0 * np.pi * (1.0 - math.cos(half))))]
    coeffs = sh.window(sh.project_latlong(rest.reshape(h, w, 3), 2), window)
    return enc.Encoding.from_array("l2+caps", np.concatenate([coeffs.reshape(-1), slots.reshape(-1)]))


def extraction_variants(img: np.ndarray, light: enc.Radiance, e_ref: np.ndarray) -> dict:
    """``l2+caps`` (51 floats) with each choice of the extraction changed, and with fewer cap slots."""
    def caps(**kw):
        return enc.encode("l2+caps", light, options=enc.EncodeOptions(caps=enc.CapOptions(**kw)))

    variants = {
        "texels removed, moment caps of the cluster power": removed_texels(img, light, background=False),
        "texels replaced by the local background": removed_texels(img, light, background=True),
        "texels removed, residual windowed (auto)": removed_texels(img, light, background=False,
                                                                   window=sh.WindowKind.AUTO),
        "texels removed, residual windowed (hann)": removed_texels(img, light, background=False,
                                                                   window=sh.WindowKind.HANN),
        "projection subtracted, moment caps, radiance fitted, no split": caps(fit_shapes=False, split_clusters=False),
        "projection subtracted, caps fitted, no split": caps(split_clusters=False),
        "projection subtracted, moment caps, radiance fitted, split": caps(fit_shapes=False),
        "l2+caps (projection subtracted, caps fitted, split)": caps(),
    }
    out = {name: _summary(e.irradiance_f64(NORMALS), e_ref) for name, e in variants.items()}
    for k in range(enc.MAX_CAPS + 1):
        e = caps(max_caps=k)
        out[f"l2+caps, {k} slots ({e.floats} floats)"] = _summary(e.irradiance_f64(NORMALS), e_ref)
    return out


def synthetic_maps(height: int = 256, width: int = 512, supersample: int = 4) -> dict[str, np.ndarray]:
    """Lights the HDRIs lack, as ``[height, width, 3]`` maps over the built-in sky's gradient (each texel the
    mean of ``supersample**2`` sub-texels): many small lights, two suns close together, a large window,
    strip lights, a sun at the horizon, a ring of glow around it."""
    off = (np.arange(supersample) + 0.5) / supersample
    uu, vv = np.meshgrid((np.arange(width)[:, None] + off).reshape(-1) / width,
                         (np.arange(height)[:, None] + off).reshape(-1) / height)
    d = cv.latlong_to_direction(uu, vv)
    up = np.sqrt(np.clip(d[..., 1:2], 0.0, 1.0))
    sky = np.where(d[..., 1:2] >= 0.0, (1.0 - up) * [0.9, 0.95, 1.0] + up * [0.25, 0.45, 0.95], [0.18, 0.16, 0.14])

    def disc(axis, degrees, radiance):
        axis = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
        return (d @ axis > math.cos(math.radians(degrees)))[..., None] * np.asarray(radiance, dtype=np.float64)

    def box(u0, v0, du, dv, radiance):  # a lat-long rectangle of half-sizes du, dv in degrees
        inside = (np.abs(uu - u0) < du / 360.0) & (np.abs(vv - v0) < dv / 180.0)
        return inside[..., None] * np.asarray(radiance, dtype=np.float64)

    rng = np.random.default_rng(7)
    lights = sum(disc(rng.normal(size=3), rng.uniform(0.5, 3.0), rng.uniform(50, 2000) * np.array([1.0, 0.9, 0.7]))
                 for _ in range(12))
    strip = box(0.3, 0.4, 1.0, 30.0, [400.0, 400.0, 380.0])
    maps = {
        "twelve small lights": 0.3 * sky + lights,
        "two suns 10 degrees apart": sky + disc([0.3, 0.8, 0.2], 1.15, 5000) + disc([0.45, 0.75, 0.1], 1.15, 4000),
        "a window 80 x 20 degrees": 0.05 * sky + box(0.5, 0.45, 40.0, 10.0, [30.0, 30.0, 28.0]),
        "a strip light 2 x 60 degrees": 0.1 * sky + strip,
        "three strip lights": 0.1 * sky + strip + box(0.5, 0.4, 1.0, 30.0, [400.0, 400.0, 380.0])
        + box(0.75, 0.4, 1.0, 30.0, [400.0, 400.0, 380.0]),
        "a sun at the horizon": sky + disc([0.0, 0.05, -1.0], 1.15, 5000),
        "a ring of glow 4 degrees tall": 0.2 * sky + box(0.5, 0.5, 180.0, 2.0, [20.0, 18.0, 15.0]),
    }
    shape = (height, supersample, width, supersample, 3)
    return {name: img.reshape(shape).mean(axis=(1, 3)) for name, img in maps.items()}


def synthetic() -> dict:
    """``l2``, ``l4`` and ``l2+caps`` on :func:`synthetic_maps`."""
    out = {}
    for name, img in synthetic_maps().items():
        light = enc.Radiance.from_latlong(img)
        e_ref = enc.reference_irradiance(light, NORMALS)
        out[name] = {k: _summary(enc.encode(k, light).irradiance(NORMALS), e_ref) for k in ("l2", "l4", "l2+caps")}
    return out


def measure(path: Path) -> dict:
    """Everything above for one map."""
    img = read_exr(path).astype(np.float64)
    light = enc.Radiance.from_latlong(img)
    e_ref = enc.reference_irradiance(light, NORMALS)
    e_full = full_irradiance(img, NORMALS)
    e_box = brute_force_irradiance(box_downsample(img, enc.REFERENCE_HEIGHT, enc.REFERENCE_WIDTH), NORMALS)
    rows = {}
    for kind in enc.EncodingKind:
        encoding = enc.encode(kind, light)
        e = encoding.irradiance(NORMALS)
        rows[kind.value] = {"floats": encoding.floats, **_summary(e, e_ref), "vs_full_map": _summary(e, e_full),
                            "vs_box_reference": _summary(e, e_box)}
        if kind is enc.EncodingKind.L2_CAPS:
            axes, halves, radiance = encoding.caps()
            rows[kind.value]["caps"] = [{"direction": d.tolist(), "half_angle_deg": math.degrees(a),
                                         "radiance": r.tolist()} for d, a, r in zip(axes, halves, radiance)]
    return {"map": path.stem, "size": [int(img.shape[1]), int(img.shape[0])], "encodings": rows,
            "references": references(img, light, e_full), "extraction": extraction_variants(img, light, e_ref)}


def sphere_normals(size: int, view: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normals ``[M, 3]`` of an orthographic ``size x size`` sphere seen from ``view``, and its mask
    ``[size, size]``."""
    c = (np.arange(size) + 0.5) / size * 2.0 - 1.0
    x, y = np.meshgrid(c, -c)
    mask = x * x + y * y < 1.0
    z = np.sqrt(np.maximum(0.0, 1.0 - x * x - y * y))
    forward = view / np.linalg.norm(view)
    right = np.cross([0.0, 1.0, 0.0], forward)
    right /= np.linalg.norm(right)
    up = np.cross(forward, right)
    n = x[mask][:, None] * right + y[mask][:, None] * up + z[mask][:, None] * forward
    return n, mask


def figure(maps: dict[str, Path], out: Path, size: int = 80) -> None:
    """Irradiance spheres: a row per map, the reference then each encoding (its mean error below it), seen
    from 70 degrees beside the strongest cap so that the lit side and the terminator both show."""
    columns = ("reference",) + FIGURE_KINDS
    fig = Figure(figsize=(1.1 * len(columns), 1.25 * len(maps)))  # no pyplot: no GUI backend, nothing to close
    axes = fig.subplots(len(maps), len(columns), squeeze=False)
    for row, (name, path) in zip(axes, maps.items()):
        light = enc.Radiance.from_latlong(read_exr(path))
        axes_of_caps = enc.encode("l2+caps", light).caps()[0]
        strongest = axes_of_caps[0] if axes_of_caps.size else np.array([0.0, 1.0, 0.0])
        normals, mask = sphere_normals(size, cv.rotation_y(math.radians(70.0)) @ strongest)
        e_ref = enc.reference_irradiance(light, normals)
        exposure = -math.log2(float(cv.luminance(e_ref).mean()) / 0.18)  # the mean irradiance at mid grey
        panels = [e_ref] + [enc.encode(k, light).irradiance(normals) for k in FIGURE_KINDS]
        for ax, title, e in zip(row, columns, panels):
            image = np.ones((size, size, 3))
            image[mask] = tonemap(np.maximum(e, 0.0), exposure=exposure)
            ax.imshow(image, interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            for spine in ax.spines.values():
                spine.set_visible(False)
            if title != "reference":
                ax.set_xlabel(f"{100 * enc.error_summary(e, e_ref)['mean']:.2g}% mean", fontsize=6, labelpad=1)
        row[0].set_ylabel(name, fontsize=7)
    for ax, title in zip(axes[0], columns):
        ax.set_title(title, fontsize=7)
    fig.tight_layout(pad=0.2, h_pad=0.3, w_pad=0.1)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def _cell(err: dict, digits: int = 2) -> str:
    return f"{100 * err['mean']:.{digits}f} / {100 * err['max']:.{max(1, digits - 1)}f}"


def markdown(doc: dict) -> str:
    """The tables of docs/encodings.md (mean / max in percent), from :func:`main`'s document."""
    results = doc["maps"]
    names = [r["map"] for r in results]
    encodings = _table(["encoding", "floats", *names], [
        [k.value, str(results[0]["encodings"][k.value]["floats"]), *(_cell(r["encodings"][k.value]) for r in results)]
        for k in enc.EncodingKind])
    refs = _table(["map", "box-downsampled copy", "cell moments"], [
        [r["map"], _cell(r["references"]["box_128x64"], 3), _cell(r["references"]["cell_moment_128x64"], 4)]
        for r in results])
    variants = _table(["extraction", *names], [
        [name, *(_cell(r["extraction"][name]) for r in results)] for name in results[0]["extraction"]])
    kinds = list(next(iter(doc["synthetic"].values())))
    synthetic = _table(["map", *kinds], [[name, *(_cell(v[k]) for k in kinds)] for name, v in doc["synthetic"].items()])
    return "\n\n".join([encodings, refs, variants, synthetic])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    default = os.environ.get("SHPROBE_HDRI_DIR") or str(REPO.parent / "shared" / "hdri")
    parser.add_argument("--hdri", default=default, help="folder of lat-long EXRs")
    parser.add_argument("--out", default=str(REPO / "docs" / "encodings"), help="where table.json and spheres.png go")
    args = parser.parse_args(argv)
    paths = sorted(Path(args.hdri).glob("*.exr"))
    if not paths:
        print(f"no .exr in {args.hdri}", file=sys.stderr)
        return 2
    results = []
    for path in paths:
        results.append(measure(path))
        print(f"{path.stem}: done", file=sys.stderr, flush=True)
    out = Path(args.out)
    doc = {"normals": enc.ERROR_NORMALS, "error": "|E - E_ref| / mean(E_ref), luminance",
           "reference": "cell-moment convolution, 128x64 cells", "maps": results, "synthetic": synthetic()}
    with atomic_path(out / "table.json") as tmp:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
    figure({p.stem: p for p in paths if p.stem in FIGURE_MAPS}, out / "spheres.png")
    print(markdown(doc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
