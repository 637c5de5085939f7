"""A two-storey courtyard building: arcades round an open court, rooms behind thin walls, an HDRI and a sun.

The test bed for light leaking through thin walls: every wall and slab (0.12 to 0.3 m) is far
thinner than a 2 m probe spacing, and sunlit rooms sit next to dark ones. Procedural, about
100k triangles (most in the columns, balusters and arches), metres, +y up. Everything but the
ground is a closed solid with its faces pointing out (boxes, walls extruded with their door and
window reveals, solids of revolution), so a point inside geometry sees back faces.

The building is a 30 m square about the origin, the same on its four sides: a quarter turn
about +y takes each wing to the next (south ``+z``, east ``+x``, north ``-z``, west ``-x``).
Across a wing, by distance from the centre::

    0     .. 6.75   the court, open to the sky; a round fountain basin (radius 1.5 m) in its middle
    6.75  .. 7.25   the arcades: five 2.8 m bays per side on round columns centred at 7.0 m, round
                    arches (radius 1.1 m) springing at 2.45 m; the upper arcade the same 4 m higher,
                    with a 1 m balustrade between its columns
    7.25  .. 10.0   the galleries (2.75 m wide), under the floor slab and the roof
    10.0  .. 10.2   the court-side room walls (0.2 m): a door (1.2 x 2.5 m) and a window into each room
    10.2  .. 14.7   the rooms, 4.5 m deep, separated by 0.12 m partitions
    14.7  .. 15.0   the outer walls (0.3 m), rising to a parapet at 8.6 m

Heights: ground floor at 0, ceiling at 3.75; floor slab 3.75 .. 4.0; upper ceiling at 7.75;
roof slab 7.75 .. 8.0, terracotta on top (the roof covers the galleries and rooms, not the
court). The ground is a one-sided 36 m square at ``y = 0``. Bounds: ``[-18, 0, -18]`` to
``[18, 8.6, 18]``.

Rooms ``{wing}_{room}_{storey}`` (``storey`` ground or upper), along the wing (``u``: ``x`` on
the south wing, each quarter turn carries it on, so ``south_corner`` is the south-west corner),
with their windows in the outer wall (1.4 m wide, sill 1.0 m and head 2.6 m above the floor):

    corner  u -14.7 .. -10.2    one window; a door (1.0 x 2.2 m) through the partition into r1
    r1      u -10.08 .. -3.42   two windows
    r2      u -3.30 .. 3.30     two windows
    r3      u 3.42 .. 10.0      none

The sky is the courtyard's (:mod:`shprobe.scenes.courtyard`): ``{hdri}.exr`` from the HDRI
folder when present, else the procedural sky. The sun stands ``sun_elevation`` degrees up at
``sun_azimuth`` degrees from +z towards +x (default 40 and 30: over the south roof). It lights
a quarter of the court floor (its north-west part), the north and west arcades and, through
their windows, the south rooms and (grazing) the east ones: ``south_r2_*`` gets sun patches on
its floor, ``south_r3_*`` behind its 0.12 m partition none at all (its only openings face away
from the sun). With the HDRI the map is turned so
its own sun (dim and low in ``courtyard.exr``) lies at the sun's azimuth and the
:class:`~shprobe.scene.Sun` has ``sun_irradiance``; the procedural sky is drawn with its disc
there and the disc becomes the Sun. ``scene.metadata``: ``sky``, ``suggested_spacing`` (2.0 m),
``rooms`` (every room's air as a ``[lo, hi]`` box), ``court`` (the court's air),
``leak_pairs`` (``{"lit", "dark", "wall"}``: the sunlit room, its dark neighbour and the
partition's box), ``wall_thickness`` and ``sun_elevation`` / ``sun_azimuth`` (degrees).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shprobe.errors import InvalidArgumentError
from shprobe.imageio import read_exr
from shprobe.scene import EnvironmentLight, Material, Scene, Sun

from ._build import Builder, box_faces
from .skies import brightest_direction, find_hdri, procedural_sky_and_sun

__all__ = ["build", "solids", "Solid", "materials", "sun_direction", "WINGS"]

WINGS = ("south", "east", "north", "west")
"""The wings in order of quarter turns about +y from the south one (``+z``)."""

# Distances from the centre across a wing (``v``), metres.
OUTER = 15.0           # outer face of the outer walls
OUTER_IN = 14.7        # their inner face
ROOM_IN = 10.2         # the rooms' side of the court-side walls
GALLERY_OUT = 10.0     # the galleries' side of them
ARCADE_OUT = 7.25      # the arcades' gallery face
COLUMN_LINE = 7.0      # column centres
ARCADE_IN = 6.75       # the arcades' court face (and the edge of slabs and roof)
GROUND = 18.0          # half the ground's side
# Along a wing (``u``), metres.
COLUMNS = (-7.0, -4.2, -1.4, 1.4, 4.2, 7.0)   # column centres; the last is the next wing's first
PIER = 0.6             # arcade width over a column (the abacus' side)
PARTITIONS = (-10.14, -3.36, 3.36)            # partition centres
PARTITION = 0.12       # partition thickness
# Heights above a storey's floor, metres.
STOREY = 4.0           # floor to floor
CEILING = 3.75         # floor to ceiling (the slabs are 0.25 m)
PLINTH = 0.25          # top of a column's square plinth
CAPITAL = 2.33         # top of its capital, under the abacus
IMPOST = 2.45          # top of the abacus, where the arches spring
ROOF = 8.0             # top of the roof slab
PARAPET = 8.6          # top of the outer walls
SUGGESTED_SPACING = 2.0

ROOM_WINDOWS = {"corner": 1, "r1": 2, "r2": 2, "r3": 0}
"""Windows in the outer wall of each room (both storeys, every wing)."""
WINDOW = (1.4, 1.0, 2.6)        # width, sill, head (m above the floor)
DOOR = (1.2, 2.5)               # court-side doors: width, height
COURT_WINDOW = (1.2, 1.0, 2.4)  # court-side windows: width, sill, head; 2 m along from the door
CORNER_DOOR = (1.0, 2.2)        # through the corner room's partition: width, height

_QUARTER = ((1, 0), (0, 1), (-1, 0), (0, -1))  # (cos, sin) of k quarter turns, exact


@dataclass(frozen=True)
class Solid:
    """A closed triangle mesh with faces pointing out: ``positions [V, 3]`` metres, ``indices [T, 3]``."""

    name: str
    positions: np.ndarray
    indices: np.ndarray
    material: str | np.ndarray
    """A key of :func:`materials`, or ``[T]`` keys, one per triangle."""


def materials() -> dict[str, Material]:
    """The scene's materials by key (new objects on each call)."""
    return {
        "paving": Material(base_color=(0.45, 0.42, 0.38), roughness=0.9, name="paving"),
        "plaster": Material(base_color=(0.75, 0.7, 0.62), roughness=0.8, name="plaster"),
        "ochre": Material(base_color=(0.72, 0.52, 0.3), roughness=0.8, name="ochre plaster"),
        "stone": Material(base_color=(0.62, 0.6, 0.55), roughness=0.6, name="stone"),
        "terracotta": Material(base_color=(0.6, 0.32, 0.22), roughness=0.7, name="terracotta"),
    }


def sun_direction(elevation: float, azimuth: float) -> np.ndarray:
    """Unit direction ``[3]`` towards a sun ``elevation`` degrees up, ``azimuth`` degrees from +z towards +x."""
    e, a = np.deg2rad(float(elevation)), np.deg2rad(float(azimuth))
    return np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])


# ----------------------------------------------------------------------------- primitives


def _to_world(local, wing: int) -> np.ndarray:
    """Wing-frame points ``[..., 3]`` as ``(u, y, v)`` to world ``(x, y, z)``: ``wing`` quarter turns about +y."""
    p = np.asarray(local, dtype=np.float64)
    c, s = _QUARTER[wing % 4]
    u, y, v = p[..., 0], p[..., 1], p[..., 2]
    return np.stack([c * u + s * v, y, -s * u + c * v], axis=-1)


def _box(name, lo, hi, material, wing: int) -> Solid:
    """An axis-aligned box given by wing-frame corners ``(u, y, v)``."""
    corners = _to_world([lo, hi], wing)
    return Solid(name, *box_faces(corners.min(axis=0), corners.max(axis=0)), material)


class _Polygon:
    """A triangulated planar region in ``(s, t)``: shared vertices, counter-clockwise triangles."""

    def __init__(self):
        self.points: list[tuple[float, float]] = []
        self.triangles: list[tuple[int, int, int]] = []
        self._ids: dict[tuple[float, float], int] = {}

    def vertex(self, s: float, t: float) -> int:
        key = (round(float(s), 9), round(float(t), 9))
        if key not in self._ids:
            self._ids[key] = len(self.points)
            self.points.append(key)
        return self._ids[key]

    def quad(self, a, b, c, d) -> None:
        """The quad of points ``a, b, c, d`` (``(s, t)``, counter-clockwise) as two triangles."""
        i, j, k, m = (self.vertex(*p) for p in (a, b, c, d))
        self.triangles += [(i, j, k), (i, k, m)]


def _extrude(face: _Polygon, w0: float, w1: float, axes: tuple[int, int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The prism swept by ``face`` from ``w = w0`` to ``w1 > w0``, as ``(positions [V, 3], indices [T, 3])``.

    ``axes`` gives the wing-frame axes (0 ``u``, 1 ``y``, 2 ``v``) of ``s``, ``t`` and ``w``.
    The side walls follow the region's boundary edges (those of one triangle only), so holes
    and notches get their reveals. Faces point out.
    """
    pts = np.asarray(face.points, dtype=np.float64)
    tri = np.asarray(face.triangles, dtype=np.int64)
    n = len(pts)
    stw = np.concatenate([np.column_stack([pts, np.full(n, w0)]), np.column_stack([pts, np.full(n, w1)])])
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    boundary = edges[~np.isin(edges[:, 1] * n + edges[:, 0], edges[:, 0] * n + edges[:, 1])]
    a, b = boundary[:, 0], boundary[:, 1]
    sides = np.concatenate([np.stack([a, b, b + n], axis=1), np.stack([a, b + n, a + n], axis=1)])
    idx = np.concatenate([tri[:, ::-1], tri + n, sides])
    local = np.empty_like(stw)
    local[:, list(axes)] = stw
    if np.linalg.det(np.eye(3)[list(axes)]) < 0:  # an odd permutation mirrors the winding
        idx = idx[:, ::-1]
    return local, idx


def _wall(name, s0, s1, t0, t1, w0, w1, openings, material, wing: int, axes=(0, 1, 2)) -> Solid:
    """A wall ``s0..s1 x t0..t1`` thick ``w0..w1`` less rectangular ``openings`` ``(sa, sb, ta, tb)``.

    The face is cut into the grid of every opening's edges, less the cells inside an opening.
    """
    ss = sorted({s0, s1, *(o[0] for o in openings), *(o[1] for o in openings)})
    ts = sorted({t0, t1, *(o[2] for o in openings), *(o[3] for o in openings)})
    face = _Polygon()
    for sa, sb in zip(ss[:-1], ss[1:]):
        for ta, tb in zip(ts[:-1], ts[1:]):
            sm, tm = 0.5 * (sa + sb), 0.5 * (ta + tb)
            if not any(o[0] < sm < o[1] and o[2] < tm < o[3] for o in openings):
                face.quad((sa, ta), (sb, ta), (sb, tb), (sa, tb))
    pos, idx = _extrude(face, w0, w1, axes)
    return Solid(name, _to_world(pos, wing), idx, material)


def _arcade(name, t0, t1, segments: int, wing: int) -> Solid:
    """A wing's arcade, ``u`` from -7.25 to 6.75, ``y`` from ``t0`` (the imposts) to ``t1``.

    Its face is the rectangle less a half disc between each pair of neighbouring columns,
    each arch drawn with ``segments`` steps: piers as quads, each arch's spandrels as
    trapezoids from the intrados up to the top.
    """
    radius = 0.5 * (COLUMNS[1] - COLUMNS[0] - PIER)
    face = _Polygon()
    left = -ARCADE_OUT
    theta = np.linspace(np.pi, 0.0, segments + 1)
    for c0, c1 in zip(COLUMNS[:-1], COLUMNS[1:]):
        centre = 0.5 * (c0 + c1)
        s = centre + radius * np.cos(theta)
        t = t0 + radius * np.sin(theta)
        face.quad((left, t0), (s[0], t0), (s[0], t1), (left, t1))
        for k in range(segments):
            face.quad((s[k], t[k]), (s[k + 1], t[k + 1]), (s[k + 1], t1), (s[k], t1))
        left = s[-1]
    face.quad((left, t0), (ARCADE_IN, t0), (ARCADE_IN, t1), (left, t1))
    pos, idx = _extrude(face, ARCADE_IN, ARCADE_OUT, (0, 1, 2))
    return Solid(name, _to_world(pos, wing), idx, material="stone")


def _lathe(profile, segments: int) -> tuple[np.ndarray, np.ndarray]:
    """A solid of revolution about the y axis: ``profile [P, 2]`` of ``(radius, y)`` from the axis back to it.

    The first and last points lie on the axis (radius 0), the others off it, no two in a row
    the same. Returns ``(positions [V, 3], indices [T, 3])`` with faces pointing out.
    """
    prof = np.asarray(profile, dtype=np.float64)
    ring = prof[1:-1]
    phi = 2.0 * np.pi * np.arange(segments) / segments
    pts = np.stack([ring[:, :1] * np.cos(phi), np.broadcast_to(ring[:, 1:], (len(ring), segments)),
                    -ring[:, :1] * np.sin(phi)], axis=-1).reshape(-1, 3)
    bottom, top = len(pts), len(pts) + 1
    pos = np.concatenate([pts, [[0.0, prof[0, 1], 0.0], [0.0, prof[-1, 1], 0.0]]])
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces = [np.stack([np.full(segments, bottom), jn, j], axis=1)]
    for r in range(len(ring) - 1):
        a, b = r * segments + j, r * segments + jn
        faces += [np.stack([a, b, b + segments], axis=1), np.stack([a, b + segments, a + segments], axis=1)]
    last = (len(ring) - 1) * segments
    faces.append(np.stack([last + j, last + jn, np.full(segments, top)], axis=1))
    return pos, np.concatenate(faces)


def _turned(name, profile, segments: int, centre, material) -> Solid:
    """:func:`_lathe` of ``profile`` moved to the world point ``centre`` ``(x, y, z)``."""
    pos, idx = _lathe(profile, segments)
    return Solid(name, pos + np.asarray(centre, dtype=np.float64), idx, material)


def _arc(cr: float, cy: float, radius: float, a0: float, a1: float, n: int) -> np.ndarray:
    """``n`` points ``[n, 2]`` of ``(radius, y)`` on a circle about ``(cr, cy)``, angles ``a0..a1`` degrees."""
    a = np.deg2rad(np.linspace(a0, a1, n))
    return np.column_stack([cr + radius * np.cos(a), cy + radius * np.sin(a)])


def _profile(*pieces) -> np.ndarray:
    """Profile pieces ``[k, 2]`` joined, a point equal to the one before it dropped."""
    p = np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1, 2) for x in pieces])
    keep = np.concatenate([[True], np.any(np.abs(np.diff(p, axis=0)) > 1e-12, axis=1)])
    return p[keep]


def _column_profile() -> np.ndarray:
    """From plinth (``PLINTH``) to abacus (``CAPITAL``), m above the floor: Attic base, shaft with entasis, echinus."""
    y = np.linspace(0.49, 2.05, 7)
    shaft = np.column_stack([0.21 - 0.035 * ((y - y[0]) / (y[-1] - y[0])) ** 2, y])
    a = np.deg2rad(np.linspace(0.0, 90.0, 5))
    echinus = np.column_stack([0.175 + 0.125 * np.sin(a), CAPITAL - 0.17 * np.cos(a)])
    return _profile(
        [0.0, PLINTH], _arc(0.27, 0.305, 0.055, -90, 90, 5),     # lower torus
        [[0.25, 0.37], [0.235, 0.4]], _arc(0.245, 0.46, 0.03, -90, 90, 5),  # scotia, upper torus
        shaft, _arc(0.175, 2.075, 0.025, -90, 90, 5),            # astragal
        [0.175, 2.16], echinus, [0.0, CAPITAL],
    )


def _baluster_profile() -> np.ndarray:
    """A vase baluster 0.76 m tall, at most 0.07 m in radius."""
    return _profile([[0.0, 0.0], [0.06, 0.0], [0.06, 0.05], [0.04, 0.07], [0.035, 0.12], [0.05, 0.2],
                     [0.07, 0.3], [0.065, 0.38], [0.045, 0.46], [0.03, 0.55], [0.035, 0.62], [0.055, 0.66],
                     [0.055, 0.76], [0.0, 0.76]])


def _fountain_profiles() -> tuple[np.ndarray, np.ndarray]:
    """The basin (radius 1.5 m, rim 0.5 m up, floor 0.2 m) and the bowl on its stem (1.2 m tall)."""
    basin = _profile([[0.0, 0.0], [1.5, 0.0], [1.5, 0.45]], _arc(1.45, 0.45, 0.05, 0, 180, 7),
                     [[1.3, 0.2], [0.0, 0.2]])
    bowl = _profile([[0.0, 0.2], [0.22, 0.2], [0.15, 0.35]], _arc(0.1, 1.2, 0.4, -90, 0, 6),
                    [[0.42, 1.2], [0.1, 1.1], [0.0, 1.1]])
    return basin, bowl


# ----------------------------------------------------------------------------- the building


def _room_spans() -> dict[str, tuple[float, float]]:
    """Each room's extent along a wing (``u``, metres)."""
    h = 0.5 * PARTITION
    p = PARTITIONS
    return {"corner": (-OUTER_IN, p[0] - h), "r1": (p[0] + h, p[1] - h), "r2": (p[1] + h, p[2] - h),
            "r3": (p[2] + h, GALLERY_OUT)}


def _windows(floor: float) -> list[tuple[float, float, float, float]]:
    """The outer-wall window openings ``(u0, u1, y0, y1)`` of one storey of a wing."""
    width, sill, head = WINDOW
    out = []
    for room, (a, b) in _room_spans().items():
        n = ROOM_WINDOWS[room]
        for k in range(n):
            c = a + (b - a) * (k + 0.5) / n
            out.append((c - width / 2, c + width / 2, floor + sill, floor + head))
    return out


def _court_openings(floor: float) -> list[tuple[float, float, float, float]]:
    """Door and window ``(u0, u1, y0, y1)`` of each side room in the court-side wall of one storey."""
    dw, dh = DOOR
    ww, sill, head = COURT_WINDOW
    out = []
    for room, (a, b) in _room_spans().items():
        if room != "corner":
            c = 0.5 * (a + b)
            out.append((c - dw / 2, c + dw / 2, floor, floor + dh))
            out.append((c + 2.0 - ww / 2, c + 2.0 + ww / 2, floor + sill, floor + head))
    return out


def _storey(wing: int, level: int, detail: float) -> list[Solid]:
    """Court-side wall, partitions, columns, arcade (and on the upper storey the balustrade) of one wing."""
    floor = level * STOREY
    top = floor + CEILING
    tag = f"{WINGS[wing]}.{('ground', 'upper')[level]}"
    out = [_wall(f"{tag}.court wall", -OUTER_IN, GALLERY_OUT, floor, top, GALLERY_OUT, ROOM_IN,
                 _court_openings(floor), "ochre", wing)]
    dw, dh = CORNER_DOOR
    mid = 0.5 * (ROOM_IN + OUTER_IN)
    for k, u in enumerate(PARTITIONS):
        door = [(mid - dw / 2, mid + dw / 2, floor, floor + dh)] if k == 0 else []
        out.append(_wall(f"{tag}.partition {k}", ROOM_IN, OUTER_IN, floor, top, u - PARTITION / 2,
                         u + PARTITION / 2, door, "plaster", wing, axes=(2, 1, 0)))
    out += _columns(tag, floor, wing, detail)
    out.append(_arcade(f"{tag}.arcade", floor + IMPOST, top, max(6, round(40 * detail)), wing))
    if level == 1:
        out += _balustrade(tag, floor, wing, detail)
    return out


def _columns(tag: str, floor: float, wing: int, detail: float) -> list[Solid]:
    """A wing's five columns of one storey (the sixth is the next wing's): plinth, turned shaft, abacus."""
    segments = max(8, round(24 * detail))
    profile = _column_profile()
    h, v = PIER / 2, COLUMN_LINE
    out = []
    for k, u in enumerate(COLUMNS[:-1]):
        c = f"{tag}.column {k}"
        out += [_box(f"{c} plinth", (u - h, floor, v - h), (u + h, floor + PLINTH, v + h), "stone", wing),
                _turned(f"{c} shaft", profile, segments, _to_world([u, floor, v], wing), "stone"),
                _box(f"{c} abacus", (u - h, floor + CAPITAL, v - h), (u + h, floor + IMPOST, v + h), "stone", wing)]
    return out


def _balustrade(tag: str, floor: float, wing: int, detail: float) -> list[Solid]:
    """Between the upper columns: a bottom rail 0.12 m high, seven balusters per bay, a handrail up to 1.0 m.

    The handrail (0.32 m wide) runs into the column shafts; the rail (0.28 m) stops at the plinths.
    """
    segments = max(6, round(10 * detail))
    profile = _baluster_profile()
    v = COLUMN_LINE
    out = []
    for k, (c0, c1) in enumerate(zip(COLUMNS[:-1], COLUMNS[1:])):
        a, b = c0 + PIER / 2, c1 - PIER / 2
        out.append(_box(f"{tag}.rail {k}", (a, floor, v - 0.14), (b, floor + 0.12, v + 0.14), "stone", wing))
        out.append(_box(f"{tag}.handrail {k}", (c0 + 0.19, floor + 0.88, v - 0.16), (c1 - 0.19, floor + 1.0, v + 0.16),
                        "stone", wing))
        for j in range(7):
            u = a + (b - a) * (j + 0.5) / 7
            out.append(_turned(f"{tag}.baluster {k}.{j}", profile, segments,
                               _to_world([u, floor + 0.12, COLUMN_LINE], wing), "stone"))
    return out


def _roof(tag: str, wing: int) -> Solid:
    """The roof slab: terracotta on top, plaster below and round its edges."""
    slab = _box(f"{tag}.roof", (-OUTER_IN, STOREY + CEILING, ARCADE_IN), (ARCADE_IN, ROOF, OUTER_IN), "plaster", wing)
    p = slab.positions[slab.indices]
    up = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 1] > 0
    return Solid(slab.name, slab.positions, slab.indices, np.where(up, "terracotta", "plaster"))


def _wing(wing: int, detail: float) -> list[Solid]:
    """One wing: outer wall, floor slab, roof, and both storeys."""
    tag = WINGS[wing]
    windows = _windows(0.0) + _windows(STOREY)
    out = [
        _wall(f"{tag}.outer wall", -OUTER, OUTER_IN, 0.0, PARAPET, OUTER_IN, OUTER, windows, "plaster", wing),
        _box(f"{tag}.floor slab", (-OUTER_IN, CEILING, ARCADE_IN), (ARCADE_IN, STOREY, OUTER_IN), "plaster", wing),
        _roof(tag, wing),
    ]
    return out + _storey(wing, 0, detail) + _storey(wing, 1, detail)


def solids(detail: float = 1.0) -> list[Solid]:
    """Every closed solid of the building and the fountain (the ground plane is not among them)."""
    detail = float(detail)
    if not 0.1 <= detail <= 10.0:
        raise InvalidArgumentError("detail", f"must lie in [0.1, 10], got {detail}")
    basin, bowl = _fountain_profiles()
    segments = max(12, round(64 * detail))
    out = [_turned("fountain basin", basin, segments, (0.0, 0.0, 0.0), "stone"),
           _turned("fountain bowl", bowl, segments, (0.0, 0.0, 0.0), "stone")]
    for wing in range(4):
        out += _wing(wing, detail)
    return out


# ----------------------------------------------------------------------------- lights and metadata


def _sky(hdri: str | None, intensity: float, direction: np.ndarray, irradiance) -> tuple[EnvironmentLight, Sun, str]:
    """The environment, the sun towards ``direction`` and the ``sky`` label, as :func:`courtyard.build` finds them."""
    path = find_hdri(hdri) if hdri else None
    if path is not None:
        image = read_exr(path)
        own = brightest_direction(EnvironmentLight(image))
        turn = np.arctan2(direction[0], direction[2]) - np.arctan2(own[0], own[2])
        turn = float((turn + np.pi) % (2.0 * np.pi) - np.pi)
        env = EnvironmentLight(image, intensity=intensity, rotation=turn, name=str(path))
        return env, Sun(direction, irradiance, np.deg2rad(0.53)), f"hdri {path.name}"
    env, sun = procedural_sky_and_sun(sun_direction=tuple(direction))
    return EnvironmentLight(env.image, intensity=intensity, name=env.name), sun, "procedural"


def _world_box(lo, hi, wing: int) -> list[list[float]]:
    """A wing-frame box ``(u, y, v)`` as a world ``[lo, hi]``."""
    c = _to_world([lo, hi], wing)
    return [np.round(c.min(axis=0), 6).tolist(), np.round(c.max(axis=0), 6).tolist()]


def _metadata(elevation: float, azimuth: float) -> dict:
    rooms = {}
    for wing, name in enumerate(WINGS):
        for level, storey in enumerate(("ground", "upper")):
            floor = level * STOREY
            for room, (a, b) in _room_spans().items():
                rooms[f"{name}_{room}_{storey}"] = _world_box((a, floor, ROOM_IN), (b, floor + CEILING, OUTER_IN), wing)
    h = PARTITION / 2
    pairs = [{"lit": f"south_r2_{s}", "dark": f"south_r3_{s}",
              "wall": _world_box((PARTITIONS[2] - h, k * STOREY, ROOM_IN),
                                 (PARTITIONS[2] + h, k * STOREY + CEILING, OUTER_IN), 0)}
             for k, s in enumerate(("ground", "upper"))]
    return {
        "suggested_spacing": SUGGESTED_SPACING,
        "rooms": rooms,
        "court": [[-ARCADE_IN, 0.0, -ARCADE_IN], [ARCADE_IN, ROOF, ARCADE_IN]],
        "leak_pairs": pairs,
        "wall_thickness": {"partition": PARTITION, "court wall": round(ROOM_IN - GALLERY_OUT, 6),
                           "outer wall": round(OUTER - OUTER_IN, 6), "slab": STOREY - CEILING},
        "sun_elevation": float(elevation),
        "sun_azimuth": float(azimuth),
    }


def build(*, detail: float = 1.0, hdri: str | None = "courtyard", intensity: float = 1.0, sun: bool = True,
          sun_elevation: float = 40.0, sun_azimuth: float = 30.0, sun_irradiance=(8.0, 7.6, 7.0)) -> Scene:
    """The atrium building; ``detail`` scales the curved solids' tessellation (1: about 100k triangles).

    ``hdri=None`` forces the procedural sky; ``sun=False`` leaves the sky alone; the sun's
    angles are in degrees (azimuth from +z towards +x); ``sun_irradiance`` (W/m^2, RGB) is the
    HDRI sun's (the procedural sky brings its own).
    """
    mats = materials()
    b = Builder("atrium")
    g = GROUND
    b.quad([[-g, 0, -g], [g, 0, -g], [g, 0, g], [-g, 0, g]], [0, 1, 0], mats["paving"])
    for s in solids(detail):
        keys = np.broadcast_to(np.asarray(s.material), len(s.indices))
        for key in np.unique(keys):
            b.add(s.positions, s.indices[keys == key], mats[str(key)])
    direction = sun_direction(sun_elevation, sun_azimuth)
    env, disc, sky = _sky(hdri, intensity, direction, sun_irradiance)
    return b.build(environment=env, sun=disc if sun else None, sky=sky, **_metadata(sun_elevation, sun_azimuth))
