"""Converting SH coefficients between shprobe's convention and the conventions engines read.

shprobe's convention (:mod:`shprobe.conventions`): real orthonormal SH without the Condon-Shortley
phase, flat index ``l*(l+1)+m``, written on the right-handed +y-up world axes, each coefficient the
plain radiance projection ``L_lm``. Engines differ in four independent ways, each a
:class:`Convention` field and each a function here:

* **frame** (:class:`Frame`, :func:`change_frame`): the axes the polynomials are written on. A
  change of axes is an SH rotation (Ivanic-Ruedenberg, :func:`shprobe.sh.rotation_matrix`); a
  change of handedness adds the parity ``(-1)^l`` of the point reflection ``w -> -w``.
* **kind** (:class:`CoefficientKind`, :func:`kind_factors`): radiance ``L_lm``; irradiance
  ``E_lm = A_l L_lm`` with the cosine-lobe factors ``A_l`` (Ramamoorthi & Hanrahan 2001, eq. 7-9),
  so ``E(n) = sum E_lm Y_lm(n)``; either divided by pi (a white Lambertian surface's outgoing
  radiance, ``E / pi``).
* **phase** (:func:`condon_shortley_signs`): with the Condon-Shortley phase every real basis
  function of odd ``|m|`` changes sign (P.-P. Sloan, "Stupid Spherical Harmonics (SH) Tricks",
  GDC 2008, appendix A2 against A1; ``scipy.special.sph_harm_y`` carries the phase).
* **pre-scaling** (:func:`polynomial_constants`): each coefficient multiplied by the constant of its
  basis polynomial, so a shader evaluates ``sum c_i p_i(n)`` with the bare polynomials
  ``p = (1, y, z, x, xy, yz, 3z^2 - 1, xz, x^2 - y^2)`` (Sloan 2008, appendix A1). Defined to order 2.

The engines' conventions, each from its own source (``tests/test_convert.py`` evaluates each
engine's shader formula, transcribed, on the converted coefficients):

* :data:`THREEJS` - three.js ``SphericalHarmonics3`` holds radiance projections in shprobe's basis
  and frame (``src/math/SphericalHarmonics3.js``: ``getBasisAt`` is the same polynomials;
  ``getIrradianceAt`` and ``shGetIrradianceAt`` in ``ShaderChunk/lights_pars_begin.glsl.js`` apply
  RH's constants 0.886227, 2 x 0.511664, 2 x 0.429043, 0.743125, 0.247708).
* :data:`FILAMENT` - ``cmgen --sh-shader`` and ``IndirectLight::Builder::irradiance``: irradiance
  over pi, pre-scaled (``libs/ibl/src/CubemapSH.cpp``: ``computeSH`` with the Condon-Shortley phase
  in its Legendre recursion, ``preprocessSHForShader`` multiplying by ``A[i] / pi`` whose signs undo
  that phase); ``Irradiance_SphericalHarmonics`` in ``shaders/src/light_indirect.fs`` sums
  ``iblSH[i] p_i(n)`` = ``E / pi``. No statement of Filament's world axes was found; it renders glTF
  scenes (gltfio) on glTF's axes, so they are taken as shprobe's. (cmgen also mirrors the cube maps it
  makes from images unless ``--no-mirror``: that concerns projecting images, not these coefficients.)
* :data:`GLTF_IBL` - ``EXT_lights_image_based`` ``irradianceCoefficients`` [9][3]: the README says
  only "spherical harmonic coefficients for irradiance up to l=2" and cites Ramamoorthi-Hanrahan; it
  names neither the phase nor a frame. Its reference loader (Babylon.js,
  ``loaders/src/glTF/2.0/Extensions/EXT_lights_image_based.ts``) reads them with
  ``SphericalHarmonics.FromArray`` (order l00, l1-1, l10, l11, l2-2, ..., l22), divides by pi
  (``convertIrradianceToLambertianRadiance``) and renders them through ``preScaleForRendering`` with
  Babylon's basis constants, which carry the Condon-Shortley signs (``Maths/sphericalPolynomial.ts``,
  ``SH3ylmBasisConstants``). So: irradiance SH with the Condon-Shortley phase, in glTF's frame
  (right-handed, +y up, as shprobe).
* :data:`GODOT` - ``LightmapGIData`` probe SH: Godot's lightmapper accumulates radiance times the
  plain basis and scales by ``4 / ray_count`` (``modules/lightmapper_rd/lm_compute.glsl``,
  ``MODE_LIGHT_PROBES``), i.e. ``L_lm / pi``; the scene shader (``scene_forward_clustered.glsl``,
  lightmap capture) applies RH's constants to them. Godot's world is right-handed, +y up, -z forward
  (Godot manual, "Model export considerations"), as shprobe's.
* :data:`UNITY` - ``SphericalHarmonicsL2`` as Unity's renderer reads it: irradiance over pi,
  pre-scaled, standard index order (Unity's ``IProbePostProcessor.ConvertToUnityFormat``: normalisation
  folded in, divided by pi, L1 reordered to y, z, x; ``GetShaderConstantsFromNormalizedSH`` packs
  ``unity_SHAr = (sh[3], sh[1], sh[2], sh[0] - sh[6])``, ``unity_SHBr = (sh[4], sh[5], 3 sh[6], sh[7])``,
  ``unity_SHC = sh[8]`` for ``ShadeSH9``), on Unity's left-handed axes (:data:`Frame.Y_UP_LEFT`).

Coefficient arrays are ``[..., coeff_count, C]`` (``[coeff_count, 3]`` for one probe,
``[probe_count, coeff_count, 3]`` for many); float64 numpy in and out.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from . import sh
from ._arrays import as_enum, check_array
from .errors import InvalidArgumentError
from .scene import Z_UP_TO_Y_UP

__all__ = [
    "CoefficientKind",
    "Frame",
    "Convention",
    "SHPROBE",
    "THREEJS",
    "FILAMENT",
    "GLTF_IBL",
    "GODOT",
    "UNITY",
    "frame_matrix",
    "frame_change_matrix",
    "change_frame",
    "kind_factors",
    "condon_shortley_signs",
    "polynomial_constants",
    "PRESCALE_MAX_ORDER",
    "fit_order",
    "convert",
]

#: Highest order :func:`polynomial_constants` (pre-scaled coefficients) covers.
PRESCALE_MAX_ORDER = 2


class CoefficientKind(str, enum.Enum):
    """What a coefficient measures (``A_l``: the cosine-lobe factors, :func:`shprobe.sh.cosine_lobe_factors`)."""

    RADIANCE = "radiance"
    """``L_lm``, the projection of radiance (shprobe's stored coefficients), W/(sr m^2)."""
    RADIANCE_OVER_PI = "radiance/pi"
    """``L_lm / pi`` (Godot's lightmap probes)."""
    IRRADIANCE = "irradiance"
    """``E_lm = A_l L_lm``: ``E(n) = sum E_lm Y_lm(n)``, W/m^2."""
    IRRADIANCE_OVER_PI = "irradiance/pi"
    """``E_lm / pi``: the radiance a white Lambertian surface sends back, W/(sr m^2)."""


class Frame(str, enum.Enum):
    """Axes the coefficients are written on (:func:`frame_matrix` maps shprobe's world to them)."""

    Y_UP_RIGHT = "y-up-right"
    """shprobe's world: right-handed, +y up, as glTF 2.0 (section 3.4), three.js and Godot (Filament assumed)."""
    Y_UP_LEFT = "y-up-left"
    """Unity's world: left-handed, +y up; a right-handed y-up direction enters with x negated, as
    UnityGLTF imports glTF (``SchemaExtensions.CoordinateSpaceConversionScale = (-1, 1, 1)``)."""
    Z_UP_RIGHT = "z-up-right"
    """Right-handed, +z up, +y forward: the inverse of the z-up import of
    :data:`shprobe.scene.Z_UP_TO_Y_UP`, so ``(x, y, z) -> (x, -z, y)``."""


@dataclass(frozen=True)
class Convention:
    """How a target writes SH coefficients (see the module docstring for each field)."""

    name: str
    """What the convention is, for messages and file headers."""
    frame: Frame = Frame.Y_UP_RIGHT
    """The axes the basis polynomials are written on."""
    kind: CoefficientKind = CoefficientKind.RADIANCE
    """What each coefficient measures."""
    condon_shortley: bool = False
    """Whether the basis carries the Condon-Shortley phase (odd ``|m|`` negated)."""
    prescaled: bool = False
    """Whether each coefficient is multiplied by its basis polynomial's constant (order <= 2 only)."""


SHPROBE = Convention("shprobe")
THREEJS = Convention("three.js SphericalHarmonics3")
FILAMENT = Convention("Filament cmgen --sh-shader", kind=CoefficientKind.IRRADIANCE_OVER_PI, prescaled=True)
GLTF_IBL = Convention("glTF EXT_lights_image_based irradianceCoefficients", kind=CoefficientKind.IRRADIANCE,
                      condon_shortley=True)
GODOT = Convention("Godot LightmapGIData probe SH", kind=CoefficientKind.RADIANCE_OVER_PI)
UNITY = Convention("Unity SphericalHarmonicsL2", frame=Frame.Y_UP_LEFT, kind=CoefficientKind.IRRADIANCE_OVER_PI,
                   prescaled=True)


# --------------------------------------------------------------------------- frames


def frame_matrix(frame: Frame | str) -> np.ndarray:
    """``[3, 3]`` orthogonal matrix taking a shprobe world vector to its coordinates in ``frame``."""
    frame = as_enum(Frame, frame, "frame")
    if frame is Frame.Y_UP_LEFT:
        return np.diag([-1.0, 1.0, 1.0])
    if frame is Frame.Z_UP_RIGHT:
        return Z_UP_TO_Y_UP.T.copy()
    return np.eye(3)


def frame_change_matrix(matrix: ArrayLike, order: int) -> np.ndarray:
    """``[K, K]`` (``K = (order+1)**2``) matrix turning coefficients of ``f`` on the old axes into
    those of the same function on new axes, where a direction's new coordinates are ``matrix @ w``:
    ``sum c'_i Y_i(matrix @ w) = sum c_i Y_i(w)``. ``matrix``: any orthogonal ``[3, 3]``; a reflection
    (determinant -1) is the rotation ``-matrix`` after the parity ``(-1)^l`` of ``w -> -w``."""
    m = check_array("matrix", matrix, shape=(3, 3))
    err = np.abs(m @ m.T - np.eye(3)).max()
    if err > 1e-6:
        raise InvalidArgumentError("matrix", f"is not orthogonal (|M M^T - I| = {err:.3g})")
    if np.linalg.det(m) > 0.0:
        return sh.rotation_matrix(m, order)
    parity = np.repeat((-1.0) ** np.arange(order + 1), 2 * np.arange(order + 1) + 1)
    return sh.rotation_matrix(-m, order) * parity[None, :]


def change_frame(coeffs: ArrayLike, matrix: ArrayLike) -> np.ndarray:
    """Coefficients ``[..., K, C]`` rewritten on new axes (``matrix`` as :func:`frame_change_matrix`)."""
    c, order = _coefficients(coeffs)
    return np.einsum("ij,...jc->...ic", frame_change_matrix(matrix, order), c)


# --------------------------------------------------------------------------- per-coefficient factors


def _per_coefficient(band_values: np.ndarray) -> np.ndarray:
    return np.repeat(band_values, 2 * np.arange(band_values.shape[0]) + 1)


def kind_factors(kind: CoefficientKind | str, order: int) -> np.ndarray:
    """``[K]`` factors taking radiance projections ``L_lm`` to coefficients of ``kind``."""
    kind = as_enum(CoefficientKind, kind, "kind")
    lobe = sh.cosine_lobe_factors(order)
    band = {
        CoefficientKind.RADIANCE: np.ones_like(lobe),
        CoefficientKind.RADIANCE_OVER_PI: np.full_like(lobe, 1.0 / math.pi),
        CoefficientKind.IRRADIANCE: lobe,
        CoefficientKind.IRRADIANCE_OVER_PI: lobe / math.pi,
    }[kind]
    return _per_coefficient(band)


def condon_shortley_signs(order: int) -> np.ndarray:
    """``[K]`` ``(-1)^|m|``: shprobe's coefficients times these are the Condon-Shortley-phase ones (and back)."""
    m = np.concatenate([np.arange(-l, l + 1) for l in range(int(order) + 1)])
    return np.where(np.abs(m) % 2 == 1, -1.0, 1.0)


def polynomial_constants(order: int = PRESCALE_MAX_ORDER) -> np.ndarray:
    """``[K]`` constants ``k_i`` with ``Y_i = k_i p_i`` for the polynomials ``p = (1, y, z, x, xy, yz,
    3z^2 - 1, xz, x^2 - y^2)`` (Sloan 2008, appendix A1): ``1/(2 sqrt(pi))``, ``sqrt(3)/(2 sqrt(pi))``,
    ``sqrt(15)/(2 sqrt(pi))``, ``sqrt(5)/(4 sqrt(pi))``, ``sqrt(15)/(4 sqrt(pi))``. Orders 0..2."""
    order = int(order)
    if not 0 <= order <= PRESCALE_MAX_ORDER:
        raise InvalidArgumentError("order", f"pre-scaled coefficients are defined up to order {PRESCALE_MAX_ORDER}, "
                                            f"got {order}")
    s = 2.0 * math.sqrt(math.pi)
    k = np.array([1.0, math.sqrt(3.0), math.sqrt(3.0), math.sqrt(3.0), math.sqrt(15.0), math.sqrt(15.0),
                  math.sqrt(5.0) / 2.0, math.sqrt(15.0), math.sqrt(15.0) / 2.0]) / s
    return k[: (order + 1) ** 2]


# --------------------------------------------------------------------------- whole conventions


def fit_order(coeffs: ArrayLike, order: int, *, truncate: bool = False, target: str = "the target") -> np.ndarray:
    """Coefficients ``[..., K, C]`` brought to ``order``: missing bands are zero; extra bands are an
    :class:`InvalidArgumentError` unless ``truncate`` (then they are dropped)."""
    c, have = _coefficients(coeffs)
    order = int(order)
    if have > order and not truncate:
        raise InvalidArgumentError("order", f"{target} holds SH up to order {order} ({(order + 1) ** 2} coefficients); "
                                            f"the volume has order {have}: truncate it explicitly (--truncate)")
    k = (order + 1) ** 2
    if have >= order:
        return np.ascontiguousarray(c[..., :k, :])
    out = np.zeros(c.shape[:-2] + (k, c.shape[-1]))
    out[..., : c.shape[-2], :] = c
    return out


def convert(coeffs: ArrayLike, target: Convention, source: Convention = SHPROBE) -> np.ndarray:
    """Coefficients ``[..., K, C]`` written in ``source``'s convention, rewritten in ``target``'s.

    Through shprobe's convention: the frame changes on phase-free coefficients, then the kind, the
    phase and the pre-scaling apply (each a per-coefficient factor). Going from an irradiance kind to
    a radiance kind leaves the bands whose ``A_l`` is zero (odd ``l >= 3``) at zero.
    """
    c, order = _coefficients(coeffs)
    for conv, name in ((target, "target"), (source, "source")):
        if not isinstance(conv, Convention):
            raise InvalidArgumentError(name, f"must be a Convention, got {type(conv).__name__}")
    return _from_shprobe(_to_shprobe(c, order, source), order, target)


def _factors(conv: Convention, order: int) -> np.ndarray:
    """``[K]`` the per-coefficient factors from shprobe's (in ``conv``'s frame) to ``conv``'s."""
    f = kind_factors(conv.kind, order)
    if conv.condon_shortley:
        f = f * condon_shortley_signs(order)
    if conv.prescaled:
        f = f * polynomial_constants(order)
    return f


def _from_shprobe(c: np.ndarray, order: int, conv: Convention) -> np.ndarray:
    if conv.frame is not Frame.Y_UP_RIGHT:
        c = change_frame(c, frame_matrix(conv.frame))
    return c * _factors(conv, order)[:, None]


def _to_shprobe(c: np.ndarray, order: int, conv: Convention) -> np.ndarray:
    f = _factors(conv, order)
    c = c * np.divide(1.0, f, out=np.zeros_like(f), where=f != 0.0)[:, None]
    if conv.frame is not Frame.Y_UP_RIGHT:
        c = change_frame(c, frame_matrix(conv.frame).T)
    return c


# --------------------------------------------------------------------------- helpers


def _coefficients(coeffs) -> tuple[np.ndarray, int]:
    """``coeffs`` as float64 ``[..., K, C]`` and its order."""
    c = check_array("coeffs", coeffs)
    if c.ndim < 2:
        raise InvalidArgumentError("coeffs", f"must have shape [..., coeff_count, C], got {list(c.shape)}")
    return c, sh.order_of(c.shape[-2])
