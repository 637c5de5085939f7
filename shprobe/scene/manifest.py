"""TOML scene manifests: meshes placed and re-materialed, an environment and a sun.

Manifest (``*.toml``)
---------------------
::

    name = "atrium"            # optional
    unit_scale = 1.0           # metres per file unit, applied to every mesh (default 1)

    [default_material]         # for faces without one; Material fields
    base_color = [0.8, 0.8, 0.8]

    [[mesh]]
    path = "atrium.glb"        # relative to the manifest
    translation = [0, 0, 0]    # metres, after the scale and rotation
    rotation = [0, 90, 0]      # degrees about x, then y, then z (R = Rz Ry Rx)
    scale = 1.0                # number or [sx, sy, sz]
    # matrix = [[...4 rows of 4...]]  # instead of translation/rotation/scale
    unit_scale = 0.01          # this mesh's own unit (overrides the top-level one)
    up = "y"                   # "y" (default) or "z": a z-up file is turned to +y up
    material = { base_color = [0.5, 0.5, 0.5] }     # replaces every material of the mesh
    [mesh.materials]                                # or per material name: updates fields
    lamp = { emission = [20, 20, 20] }

    [environment]              # one of path / color / procedural
    path = "sky.exr"           # lat-long EXR, relative to the manifest
    # color = [0.5, 0.6, 0.8]  # a constant sky (radiance)
    # procedural = true        # the procedural sky of shprobe.envmap
    intensity = 1.0
    rotation = 0.0             # degrees about +y

    [sun]
    direction = [0.3, 1.0, 0.2]
    irradiance = [5, 5, 5]     # W/m^2, or radiance = [...] W/(sr m^2)
    angular_diameter = 0.53    # degrees

Unknown keys and values of the wrong type raise :class:`SceneError` naming the key.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser as the tomli package
    import tomli as tomllib

from ..envmap import procedural_sky
from ..errors import ImageError, InvalidArgumentError, SceneError
from ..imageio import read_exr
from .core import EnvironmentLight, Material, Scene, Sun
from .formats import load_mesh
from .parts import MeshPart, existing_file, scene_from_parts


# ---------------------------------------------------------------- manifest


class _Keys:
    """Reads a manifest table, checking types and that no unknown keys remain."""

    def __init__(self, path: Path, table, where: str):
        self.path, self.where = path, where
        if not isinstance(table, dict):
            raise SceneError(path, f"{where or 'manifest'} must be a table, got {type(table).__name__}")
        self.table = dict(table)
        self.seen: set[str] = set()

    def key(self, k: str) -> str:
        return f"{self.where}.{k}" if self.where else k

    def error(self, k: str, problem: str) -> SceneError:
        return SceneError(self.path, f"key '{self.key(k)}' {problem}")

    def has(self, k: str) -> bool:
        return k in self.table

    def raw(self, k: str, default=None):
        self.seen.add(k)
        return self.table.get(k, default)

    def number(self, k: str, default=None, *, positive=False, nonnegative=False):
        v = self.raw(k, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(k, f"must be a number, got {type(v).__name__} {v!r}")
        v = float(v)
        if not np.isfinite(v) or (positive and v <= 0) or (nonnegative and v < 0):
            want = "positive" if positive else "non-negative" if nonnegative else "finite"
            raise self.error(k, f"must be {want}, got {v}")
        return v

    def vector(self, k: str, n: int, default=None):
        v = self.raw(k, default)
        if v is None:
            return None
        if (
            not isinstance(v, list)
            or len(v) != n
            or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v)
        ):
            raise self.error(k, f"must be a list of {n} numbers, got {v!r}")
        a = np.asarray(v, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise self.error(k, f"must be finite, got {v!r}")
        return a

    def string(self, k: str, default=None, *, choices=None):
        v = self.raw(k, default)
        if v is None:
            return None
        if not isinstance(v, str):
            raise self.error(k, f"must be a string, got {type(v).__name__} {v!r}")
        if choices and v not in choices:
            raise self.error(k, f"must be one of {', '.join(map(repr, choices))}, got {v!r}")
        return v

    def boolean(self, k: str, default=None):
        v = self.raw(k, default)
        if v is not None and not isinstance(v, bool):
            raise self.error(k, f"must be true or false, got {v!r}")
        return v

    def table_of(self, k: str) -> "_Keys | None":
        v = self.raw(k)
        return None if v is None else _Keys(self.path, v, self.key(k))

    def done(self) -> None:
        unknown = sorted(set(self.table) - self.seen)
        if unknown:
            raise SceneError(self.path, f"unknown key '{self.key(unknown[0])}'")


def _material_fields(keys: _Keys, base: Material | None = None, *, name: str | None = None) -> Material:
    """A :class:`Material` of ``base``'s fields (its texture included) updated by the table ``keys``.

    ``name`` replaces ``base``'s name unless the table gives one.
    """
    base = base or Material()
    fields = dict(
        base_color=keys.vector("base_color", 3, list(base.base_color)),
        emission=keys.vector("emission", 3, list(base.emission)),
        roughness=keys.number("roughness", base.roughness),
        metallic=keys.number("metallic", base.metallic),
        name=keys.string("name", base.name if name is None else name),
    )
    keys.done()
    try:
        return Material(**fields, texture=base.texture)
    except InvalidArgumentError as exc:
        raise keys.error(exc.argument, exc.problem) from None


def _euler_xyz_deg(angles: np.ndarray) -> np.ndarray:
    ax, ay, az = np.deg2rad(angles)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    return rz @ ry @ rx


#: Turns a z-up file (x right, y forward, z up) into +y up (x right, -z forward).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def load_manifest(path: str | os.PathLike) -> Scene:
    """A scene from a TOML manifest (see the module docstring for the keys)."""
    p = existing_file(path)
    top = _Keys(p, _read_toml(p), "")
    for k in sorted(top.table):
        if k not in _TOP_KEYS:
            raise top.error(k, "is not a manifest key (unknown key)")
    name = top.string("name", p.stem)
    unit_scale = top.number("unit_scale", 1.0, positive=True)
    dm = top.table_of("default_material")
    default = _material_fields(dm, Material(name="default")) if dm else Material(name="default")
    meshes = top.raw("mesh", [])
    if not isinstance(meshes, list):
        raise top.error("mesh", "must be an array of tables ([[mesh]])")
    parts: list[MeshPart] = []
    for k, entry in enumerate(meshes):
        parts += _mesh_parts(_Keys(p, entry, f"mesh[{k}]"), k, default, unit_scale)
    ek = top.table_of("environment")
    # the [sun] is the sun: a procedural sky's own disc would light twice
    environment = None if ek is None else _environment(ek, sun_given=top.has("sun"))
    sk = top.table_of("sun")
    sun = None if sk is None else _sun(sk)
    top.done()
    if not meshes:
        raise SceneError(p, "manifest lists no [[mesh]]")
    return scene_from_parts(
        parts, source=p, name=name, environment=environment, sun=sun, metadata={"unit_scale": unit_scale}
    )


_TOP_KEYS = ("name", "unit_scale", "default_material", "mesh", "environment", "sun")


def _read_toml(p: Path) -> dict:
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError:
        raise SceneError(p, "not a TOML manifest (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(p, f"not a valid TOML manifest ({exc})") from None


def _placement(mk: _Keys) -> np.ndarray:
    """The ``[4, 4]`` placement of a ``[[mesh]]``: its ``matrix``, or ``translation``, ``rotation`` and ``scale``."""
    if mk.has("matrix"):
        if any(mk.has(x) for x in ("translation", "rotation", "scale")):
            raise mk.error("matrix", "excludes translation, rotation and scale")
        m = mk.raw("matrix")
        try:
            mat4 = np.asarray(m, dtype=np.float64)
        except (TypeError, ValueError):
            mat4 = None
        if mat4 is None or mat4.shape != (4, 4) or not np.all(np.isfinite(mat4)):
            raise mk.error("matrix", f"must be 4 rows of 4 numbers, got {m!r}")
        return mat4
    t = mk.vector("translation", 3, [0.0, 0.0, 0.0])
    r = mk.vector("rotation", 3, [0.0, 0.0, 0.0])
    s_raw = mk.raw("scale", 1.0)
    if isinstance(s_raw, list):
        s = mk.vector("scale", 3)
    else:
        s = np.repeat(mk.number("scale", 1.0), 3)
    if np.any(s == 0):
        raise mk.error("scale", "must be non-zero")
    mat4 = np.eye(4)
    mat4[:3, :3] = _euler_xyz_deg(r) @ np.diag(s)
    mat4[:3, 3] = t
    return mat4


def _material_overrides(mk: _Keys) -> dict[str, _Keys]:
    """The ``[mesh.materials]`` tables by material name, each checked now, whether or not the mesh has it."""
    by_name = mk.table_of("materials")
    overrides: dict[str, _Keys] = {}
    if by_name:
        for mname in list(by_name.table):
            overrides[mname] = by_name.table_of(mname)
            _material_fields(_Keys(mk.path, dict(overrides[mname].table), overrides[mname].where))
        by_name.done()
    return overrides


def _mesh_parts(mk: _Keys, k: int, default: Material, unit_scale: float) -> list[MeshPart]:
    """The parts of the ``k``-th ``[[mesh]]``, placed in the scene and with its materials replaced."""
    p = mk.path
    rel = mk.string("path")
    if rel is None:
        raise mk.error("path", "is required")
    mesh_path = (p.parent / rel).resolve() if not Path(rel).is_absolute() else Path(rel)
    scale_unit = mk.number("unit_scale", unit_scale, positive=True)
    up = mk.string("up", "y", choices=("y", "z"))
    mat4 = _placement(mk)
    override = mk.table_of("material")
    # named after the mesh it replaces every material of, unless it names itself
    override_mat = _material_fields(override, default, name=f"mesh[{k}] {Path(rel).name}") if override else None
    name_overrides = _material_overrides(mk)
    mk.done()

    mesh_parts = load_mesh(mesh_path, default_material=default)
    pre = np.eye(4)
    pre[:3, :3] = scale_unit * (Z_UP_TO_Y_UP if up == "z" else np.eye(3))
    full = mat4 @ pre
    flip = np.linalg.det(full[:3, :3]) < 0
    replaced: dict[int, Material] = {}

    def overridden(mat: Material) -> Material:
        if override_mat is not None:
            return override_mat
        if mat.name in name_overrides:
            if id(mat) not in replaced:
                keys = _Keys(p, dict(name_overrides[mat.name].table), name_overrides[mat.name].where)
                replaced[id(mat)] = _material_fields(keys, mat)
            return replaced[id(mat)]
        return mat

    parts = []
    for part in mesh_parts:
        v = part.positions @ full[:3, :3].T + full[:3, 3]
        f = part.indices[:, ::-1] if flip else part.indices
        uvs = part.uvs[:, ::-1] if flip and part.uvs is not None else part.uvs
        face = None if part.face_materials is None else [overridden(m) for m in part.face_materials]
        parts.append(MeshPart(v, f, overridden(part.material), face, part.face_material_ids, uvs))
    return parts


def _environment_image(ek: _Keys, source: str, sun_given: bool) -> tuple[np.ndarray, str]:
    """The ``[H, W, 3]`` lat-long radiance and the name of an ``[environment]`` from its one ``source`` key."""
    p = ek.path
    if source == "path":
        rel = ek.string("path")
        exr = (p.parent / rel) if not Path(rel).is_absolute() else Path(rel)
        try:
            return read_exr(exr), str(rel)
        except ImageError as exc:
            raise SceneError(p, f"key 'environment.path': {exc}") from None
    if source == "color":
        c = ek.vector("color", 3)
        if np.any(c < 0):
            raise ek.error("color", f"must be non-negative, got {c.tolist()}")
        return np.broadcast_to(c.astype(np.float32), (8, 16, 3)).copy(), f"constant {c.tolist()}"
    if ek.boolean("procedural") is not True:
        raise ek.error("procedural", "must be true when given")
    if sun_given:
        return procedural_sky(sun_irradiance=(0.0, 0.0, 0.0)), "procedural sky (its sun disc replaced by [sun])"
    return procedural_sky(), "procedural sky"


def _environment(ek: _Keys, *, sun_given: bool) -> EnvironmentLight:
    """The ``[environment]`` table's light (with a ``[sun]`` beside it, a procedural sky has no disc)."""
    sources = [x for x in ("path", "color", "procedural") if ek.has(x)]
    if len(sources) != 1:
        raise SceneError(ek.path, "[environment] needs exactly one of path, color, procedural")
    intensity = ek.number("intensity", 1.0, nonnegative=True)
    rotation = np.deg2rad(ek.number("rotation", 0.0))
    image, env_name = _environment_image(ek, sources[0], sun_given)
    ek.done()
    try:
        return EnvironmentLight(image, intensity=intensity, rotation=rotation, name=env_name)
    except InvalidArgumentError as exc:
        raise ek.error(sources[0] if exc.argument == "image" else exc.argument, exc.problem) from None


def _sun(sk: _Keys) -> Sun:
    """The ``[sun]`` table's sun."""
    direction = sk.vector("direction", 3)
    if direction is None:
        raise sk.error("direction", "is required")
    irr = sk.vector("irradiance", 3)
    rad = sk.vector("radiance", 3)
    diameter = np.deg2rad(sk.number("angular_diameter", 0.53, positive=True))
    sk.done()
    if (irr is None) == (rad is None):
        raise SceneError(sk.path, "[sun] needs exactly one of irradiance, radiance")
    try:
        return Sun(direction, irr, diameter) if irr is not None else Sun.from_radiance(direction, rad, diameter)
    except InvalidArgumentError as exc:
        raise sk.error(exc.argument, exc.problem) from None
