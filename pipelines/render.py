"""Rendered appearance of a heightfield against its target's microfacet BRDF (Mitsuba 3, optional).

Mitsuba is an optional dependency (``pip install -e .[render]``); :func:`mitsuba_available` says
whether it can be imported, and every render function raises :class:`MitsubaUnavailable` (an
``ImportError``) with the install hint when it cannot.

The scene (one image per light / view pair):

- The heightfield is one mesh copy (:func:`ndf2hf.mesh.heightfield_mesh`) instanced ``tiles`` x
  ``tiles`` times (periodic: translated copies; open: mirrored copies, as
  :func:`ndf2hf.mesh.tile_copies`), so it renders exactly as the exported tiled mesh, with a
  smooth, perfectly reflecting ``conductor`` (``material="none"``: Fresnel factor 1, so only
  geometry matters). The reference (:func:`render_reference`) is a flat ``rectangle`` with a
  ``roughconductor`` of the target's distribution and roughness, also ``material="none"``.
- The camera is an *oblique* orthographic one: parallel rays travel along ``-view`` and the image
  is the ground square of the centre copy, ``pixels`` x ``pixels``, pixel ``[row, col]`` looking at
  ``(x, y) = ((col + 0.5) / pixels * L_x, (row + 0.5) / pixels * L_y)`` of that copy (at the mean
  height), so the image is registered with ``h[y, x]`` (row 0 = y 0, shown with ``origin="upper"``
  like ``heightfield.png``). Every pixel covers the same surface area, so the mean over the image
  is the surface's macroscopic radiance towards ``view``: for a periodic heightfield exactly one
  period is averaged.
- The light comes from ``light_dir`` with irradiance 1 (perpendicular to it). A smooth mirror lit
  by a *directional* (delta) light and seen by an orthographic (delta) camera is black in a path
  tracer (no sampling strategy can connect two delta lobes), so by default the light is a far disk
  of angular radius ``light_size_deg`` (a "sun"): a facet lights up when it mirrors ``view`` into
  that disk. The reference is lit by the same disk, so both sides measure the BRDF averaged over
  the same cone and their ratio compares like with like. ``light_size_deg=0`` gives Mitsuba's
  ``directional`` emitter (exact for the reference, black for a smooth heightfield).
- ``max_depth=2`` (default): single scattering, as the microfacet BRDF of the reference is; the
  heightfield's masking and shadowing are exact, light reflected twice is lost. Larger values add
  the heightfield's interreflections.

Radiances are for irradiance 1, so a flat reference renders ``f_r(l, v) cos(theta_l)`` averaged
over the light disk. Directions are ``(theta, phi)`` in degrees, the contract's convention:
``theta`` from +z, ``phi`` from +x towards +y.

Mitsuba's ``roughconductor`` has ``alpha_u`` along the surface's first tangent ``dp/du``, which for
the ``rectangle`` used here is world +x: so ``alpha_u = target.alpha_x`` (roughness along x,
columns) and ``alpha_v = target.alpha_y`` (tests/test_render.py checks this against a heightfield
rough along x only).

Costs (2 cores, ``scalar_rgb``, defaults ``pixels=64``, ``spp=16``, ``tiles=3``): importing Mitsuba
and the first render about 0.5 s once per process; then one heightfield image about 0.02 s for
8x8 to 64x64 heightfields (0.05 s at 128x128, 0.12 s at 256x256: building the mesh's acceleration
structure, done once per scene), one reference image about 0.03 s; :func:`brdf_grid` over the 6
default directions 0.4-0.6 s for 8x8 up to 256x256 (each scene is built once and re-aimed), and
:func:`appearance_figure_data` can reuse its renders. Time grows linearly with ``spp`` and with
``pixels ** 2``. Only ``scalar_rgb`` is used by default: ``llvm_ad_rgb`` needs an LLVM that Dr.Jit
can drive, and with the wrong one it aborts the whole process (not an exception).
"""

from __future__ import annotations

import math
import sys
import threading
from dataclasses import dataclass
from numbers import Integral, Real

import numpy as np

from ndf2hf.geometry import check_boundary, check_dx, check_heightfield
from ndf2hf.mesh import heightfield_mesh, tile_copies

__all__ = [
    "BRDF_COLUMNS",
    "DEFAULT_DIRECTIONS",
    "DEFAULT_VARIANT",
    "FIGURE_DIRECTIONS",
    "MitsubaUnavailable",
    "NOISE_FREE",
    "REPORT_DIRECTIONS",
    "REPORT_PIXELS",
    "REPORT_SPP",
    "References",
    "RenderPair",
    "SMOOTH_CONDUCTOR",
    "appearance_figure_data",
    "brdf_grid",
    "brdf_rel_error",
    "brdf_table",
    "direction",
    "display_max",
    "mitsuba_available",
    "pixel_noise",
    "render_heightfield",
    "render_pairs",
    "render_references",
    "release_core",
    "spare_core",
    "reference_bsdf",
    "reference_spp",
    "render_reference",
    "render_reference_views",
    "render_views",
    "surface_spp",
]

DEFAULT_VARIANT = "scalar_rgb"
DEFAULT_SPP = 16
DEFAULT_PIXELS = 64
DEFAULT_TILES = 3
#: Angular radius (degrees) of the light disk.
DEFAULT_LIGHT_SIZE = 15.0

#: ``((light_theta, light_phi), (view_theta, view_phi))`` in degrees: mirror configurations at
#: three incidences in the xz plane and one in the yz plane (half vector = +z), and off-specular
#: pairs whose half vector tilts 15 degrees towards +x and towards +y.
DEFAULT_DIRECTIONS = (
    ((0.0, 0.0), (0.0, 0.0)),
    ((30.0, 0.0), (30.0, 180.0)),
    ((60.0, 0.0), (60.0, 180.0)),
    ((30.0, 90.0), (30.0, 270.0)),
    ((45.0, 0.0), (15.0, 180.0)),
    ((45.0, 90.0), (15.0, 270.0)),
)
#: The pairs :func:`appearance_figure_data` shows by default (indices into DEFAULT_DIRECTIONS).
FIGURE_DIRECTIONS = (1, 2, 4)

BRDF_COLUMNS = (
    "light_theta_deg", "light_phi_deg", "view_theta_deg", "view_phi_deg",
    "heightfield", "reference", "rel_diff",
)

_INSTALL_HINT = "Mitsuba 3 is not installed; install the optional extra: pip install -e '.[render]'"


#: Held by :func:`_mitsuba`, :func:`spare_core` and :func:`release_core` around Dr.Jit's thread count.
_THREADS_LOCK = threading.Lock()
#: One render at a time in this process (references rendered ahead in a background thread, and
#: the heightfield's): Mitsuba's scenes are not shared between threads here.
_RENDER_LOCK = threading.RLock()


class MitsubaUnavailable(ImportError):
    pass


def mitsuba_available() -> bool:
    """Whether Mitsuba 3 is installed, without importing it (about 1 s: it is imported when a
    render is made)."""
    import importlib.util

    return importlib.util.find_spec("mitsuba") is not None


def _mitsuba(variant: str):
    try:
        import mitsuba as mi
    except ImportError as e:
        raise MitsubaUnavailable(_INSTALL_HINT) from e
    if mi.variant() != variant:
        if variant not in mi.variants():
            raise ValueError(f"unknown Mitsuba variant {variant!r}; this build has {list(mi.variants())}")
        mi.set_variant(variant)
    with _THREADS_LOCK:  # Mitsuba renders on Dr.Jit's thread pool: as many threads as the job may use
        _set_threads(_render_threads())
    return mi


# --- checks -------------------------------------------------------------------------------------
def _check_dir(name: str, d) -> tuple[float, float]:
    try:
        theta, phi = (float(v) for v in d)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be (theta, phi) in degrees, got {d!r}") from None
    if not (math.isfinite(theta) and math.isfinite(phi)) or not 0.0 <= theta < 90.0:
        raise ValueError(f"{name}: theta must be in [0, 90) degrees (above the surface), got {d!r}")
    return theta, phi


def _check_int(name: str, v, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (Integral, np.integer)) or int(v) < lo:
        raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    return int(v)


def _check_light_size(v) -> float:
    if isinstance(v, bool) or not isinstance(v, (Real, np.floating, np.integer)):
        raise ValueError(f"light_size_deg must be a number in [0, 45], got {v!r}")
    v = float(v)
    if not (math.isfinite(v) and 0.0 <= v <= 45.0):
        raise ValueError(f"light_size_deg must be a number in [0, 45], got {v!r}")
    return v


def direction(theta_deg: float, phi_deg: float) -> np.ndarray:
    """Unit vector ``(sin t cos p, sin t sin p, cos t)`` for ``(theta, phi)`` in degrees."""
    t, p = math.radians(theta_deg), math.radians(phi_deg)
    return np.array([math.sin(t) * math.cos(p), math.sin(t) * math.sin(p), math.cos(t)])


# --- scenes -------------------------------------------------------------------------------------
SMOOTH_CONDUCTOR = {"type": "conductor", "material": "none"}


def _sampler(spp: int) -> str:
    # samplers that take this sample count as it is (Mitsuba would round it up, with a warning)
    root = math.isqrt(spp)
    if root * root == spp and spp & (spp - 1) == 0:
        return "ldsampler"
    if root * root == spp:
        return "stratified"
    return "independent"


def _look(mi, origin, forward, scale=(1.0, 1.0, 1.0)):
    # to_world whose local +z is `forward`, scaled in local x, y, z
    up = [0.0, 1.0, 0.0] if abs(forward[1]) < 0.9 else [1.0, 0.0, 0.0]
    t = mi.ScalarTransform4f().look_at(origin=list(origin), target=list(np.asarray(origin) + forward), up=up)
    return t @ mi.ScalarTransform4f().scale(list(scale))


#: Rows of the environment map that carries the disk light (columns: twice as many).
ENVMAP_ROWS = 1024


def _disk_envmap(mi, radius_deg: float, rows: int = ENVMAP_ROWS):
    """A latitude-longitude environment map, black but for a disk of angular radius ``radius_deg``
    around its +y axis (its top rows) with radiance ``1 / (pi sin^2 r)``."""
    theta = (np.arange(rows) + 0.5) * (math.pi / rows)  # the angle of each row from +y
    r = math.radians(radius_deg)
    img = np.zeros((rows, 2 * rows, 3), dtype=np.float32)
    img[theta < r] = 1.0 / (math.pi * math.sin(r) ** 2)
    return mi.Bitmap(img)


def _up_to(mi, d: np.ndarray):
    """A rotation taking +y to the unit vector ``d``."""
    d = np.asarray(d, dtype=np.float64)
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(d, a)
    x /= np.linalg.norm(x)
    z = np.cross(x, d)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, d, z
    return mi.ScalarTransform4f(m.tolist())


class _Scene:
    """One Mitsuba scene (surface, oblique orthographic camera, light) re-aimed per direction pair.

    The surface is built once (its acceleration structure too); :meth:`render` only moves the
    camera and the light, which is cheap.
    """

    def __init__(self, mi, surface: dict, *, center, size, z_lo, z_hi, spp, pixels, light_size_deg,
                 max_depth, seed):
        self.mi = mi
        self.center = np.asarray(center, dtype=np.float64)
        self.size = (float(size[0]), float(size[1]))
        self.z_top = float(z_hi) - float(self.center[2])
        self.extent = max(self.size[0], self.size[1], float(z_hi) - float(z_lo), 1e-12)
        self.light_size = light_size_deg
        self.spp, self.seed = spp, seed
        sensor = {
            "type": "orthographic",
            "near_clip": 1e-4 * self.extent,
            "far_clip": 10.0 * self.extent,
            "film": {"type": "hdrfilm", "width": pixels, "height": pixels, "rfilter": {"type": "box"},
                     "pixel_format": "rgb"},
            "sampler": {"type": _sampler(spp), "sample_count": spp},
        }
        if light_size_deg == 0.0:
            light = {"type": "directional", "irradiance": 1.0}
        else:
            # a disk of angular radius r as an environment map (an emitter, not a shape: turning it
            # to the next light direction leaves the surface's acceleration structure alone, which
            # moving a disk-shaped area light does not: 1.8 s per move at 1024^2), radiance
            # 1 / (pi sin^2 r), so the irradiance perpendicular to the light is 1
            light = {"type": "envmap", "bitmap": _disk_envmap(mi, light_size_deg)}
        self.scene = mi.load_dict({
            "type": "scene",
            # no hide_emitters: camera rays run downwards and never meet the light; and with it, an
            # instanced scene whose sensor is then moved segfaults in Mitsuba 3.9.1 (scalar_rgb)
            "integrator": {"type": "path", "max_depth": max_depth},
            "sensor": sensor,
            "light": light,
            **surface,
        })
        # re-aiming touches only the sensor and the light: traversing those alone keeps
        # ``update()`` from rebuilding the surface's acceleration structure (0.6 s at 1024^2)
        self.sensor_params = mi.traverse(self.scene.sensors()[0])
        self.light_params = mi.traverse(self.scene.emitters()[0])

    def _aim(self, light: np.ndarray, view: np.ndarray) -> None:
        mi = self.mi
        lx, ly = self.size
        # camera origins well above the highest point, along +view from the imaged ground rectangle;
        # camera space x, y in [-1, 1] run right to left and bottom to top across the image, so
        # these columns make pixel [row, col] look at (col, row) of the rectangle
        dist = (self.z_top + self.extent) / view[2]
        m = np.eye(4)
        m[:3, 0] = (-0.5 * lx, 0.0, 0.0)
        m[:3, 1] = (0.0, -0.5 * ly, 0.0)
        m[:3, 2] = -view
        m[:3, 3] = self.center + dist * view
        sp, lp = self.sensor_params, self.light_params
        sp["to_world"] = mi.ScalarTransform4f(m.tolist())
        sp["far_clip"] = float(2.0 * dist + 4.0 * self.extent)
        if self.light_size == 0.0:
            lp["to_world"] = _look(mi, (0.0, 0.0, 0.0), -light)
        else:
            lp["to_world"] = _up_to(mi, light)  # the map's +y (the disk's centre) towards the light
        sp.update()
        lp.update()

    def render(self, light_dir, view_dir) -> np.ndarray:
        self._aim(direction(*light_dir), direction(*view_dir))
        img = np.array(self.mi.render(self.scene, spp=self.spp, seed=self.seed), dtype=np.float64)
        return img[..., :3].mean(axis=-1)


def _mesh_shape(mi, vertices: np.ndarray, faces: np.ndarray, bsdf: dict):
    props = mi.Properties()
    props["bsdf"] = mi.load_dict(bsdf)
    mesh = mi.Mesh("heightfield", len(vertices), len(faces), props=props)
    params = mi.traverse(mesh)
    params["vertex_positions"] = np.ascontiguousarray(vertices, dtype=np.float32).reshape(-1)
    params["faces"] = np.ascontiguousarray(faces, dtype=np.uint32).reshape(-1)
    params.update()
    return mesh


def _render_args(spp, pixels, light_size_deg, max_depth, seed) -> dict:
    return {
        "spp": _check_int("spp", spp, 1),
        "pixels": _check_int("pixels", pixels, 1),
        "light_size_deg": _check_light_size(light_size_deg),
        "max_depth": _check_int("max_depth", max_depth, 1),
        "seed": _check_int("seed", seed, 0),
    }


def _heightfield_scene(h, *, dx, boundary, tiles, bsdf, variant, **args) -> _Scene:
    h = check_heightfield(h)
    dx = check_dx(dx)
    check_boundary(boundary)
    tiles = _check_int("tiles", tiles, 1)
    args = _render_args(**args)
    mi = _mitsuba(variant)
    # one copy in a shapegroup, instanced tiles x tiles times (one acceleration structure)
    vertices, faces = heightfield_mesh(h, dx=dx, boundary=boundary)
    ny, nx = h.shape
    ncy, ncx = (ny, nx) if boundary == "periodic" else (ny - 1, nx - 1)
    lx, ly = ncx * dx, ncy * dx
    surface = {"tile": {"type": "shapegroup",
                        "mesh": _mesh_shape(mi, vertices, faces, SMOOTH_CONDUCTOR if bsdf is None else bsdf)}}
    for j, i, my, mx in tile_copies(boundary=boundary, tiles=tiles):
        # a mirrored copy is x -> (i + 1) lx - x (resp. y): the exact mirror image of the original
        t = mi.ScalarTransform4f().translate([(i + mx) * lx, (j + my) * ly, 0.0])
        t = t @ mi.ScalarTransform4f().scale([-1.0 if mx else 1.0, -1.0 if my else 1.0, 1.0])
        surface[f"copy_{j}_{i}"] = {"type": "instance", "shapegroup": {"type": "ref", "id": "tile"}, "to_world": t}
    c = tiles // 2
    return _Scene(mi, surface, center=((c + 0.5) * lx, (c + 0.5) * ly, float(h.mean())), size=(lx, ly),
                  z_lo=float(h.min()), z_hi=float(h.max()), **args)


def _reference_scene(target, *, bsdf, tiles, variant, **args) -> _Scene:
    if bsdf is None and getattr(target, "name", None) == "heightfield":
        return _heightfield_scene(target.heightfield, dx=target.dx, boundary=target.boundary, tiles=tiles,
                                  bsdf=None, variant=variant, **args)
    bsdf = reference_bsdf(target) if bsdf is None else bsdf
    args = _render_args(**args)
    mi = _mitsuba(variant)
    surface = {"plane": {"type": "rectangle", "to_world": mi.ScalarTransform4f().scale([4.0, 4.0, 1.0]), "bsdf": bsdf}}
    return _Scene(mi, surface, center=(0.0, 0.0, 0.0), size=(1.0, 1.0), z_lo=0.0, z_hi=0.0, **args)


def render_heightfield(
    h,
    *,
    dx: float = 1.0,
    boundary: str = "open",
    light_dir=(30.0, 0.0),
    view_dir=(30.0, 180.0),
    spp: int = DEFAULT_SPP,
    pixels: int = DEFAULT_PIXELS,
    tiles: int = DEFAULT_TILES,
    light_size_deg: float = DEFAULT_LIGHT_SIZE,
    max_depth: int = 2,
    bsdf: dict | None = None,
    seed: int = 0,
    variant: str = DEFAULT_VARIANT,
) -> np.ndarray:
    """Render ``h`` (a smooth mirror by default) as seen from ``view_dir`` lit from ``light_dir``.

    Parameters
    ----------
    h : array_like
        Heights ``h[y, x]``.
    dx, boundary :
        As for :func:`ndf2hf.mesh.heightfield_mesh`.
    light_dir, view_dir : (float, float)
        ``(theta, phi)`` in degrees, theta in [0, 90).
    spp : int
        Samples per pixel (4, 16, 64, 256 use Mitsuba's low-discrepancy sampler, other squares the
        stratified one, anything else the independent one).
    pixels : int
        Image side (``pixels`` x ``pixels``), covering the ground rectangle of the centre copy.
    tiles : int
        Copies per side around (and including) the imaged one: enough while the height range times
        ``tan(theta)`` of light and view stays below ``tiles // 2`` copy widths.
    light_size_deg : float
        Angular radius of the light disk, in [0, 45]; 0 for a directional light.
    max_depth : int
        Mitsuba path length (2: single scattering).
    bsdf : dict, optional
        A Mitsuba BSDF dict for the surface instead of the smooth conductor.
    seed : int
        Sampler seed.
    variant : str
        Mitsuba variant.

    Returns
    -------
    numpy.ndarray
        Radiance, shape ``(pixels, pixels)``, float64, row ``i`` at ``y`` of the centre copy.
    """
    light_dir = _check_dir("light_dir", light_dir)
    view_dir = _check_dir("view_dir", view_dir)
    scene = _heightfield_scene(h, dx=dx, boundary=boundary, tiles=tiles, bsdf=bsdf, variant=variant, spp=spp,
                               pixels=pixels, light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    return scene.render(light_dir, view_dir)


def reference_bsdf(target) -> dict:
    """The Mitsuba BSDF that renders the target's NDF (the target's own ``bsdf()``: a
    ``roughconductor`` for Beckmann and GGX, ``alpha_u`` along x)."""
    bsdf = target.bsdf() if callable(getattr(target, "bsdf", None)) else None
    if bsdf is None:
        raise ValueError(f"no reference BSDF for target {getattr(target, 'name', type(target).__name__)!r}; "
                         "a reference needs a 'beckmann', 'ggx' or 'heightfield' target (one whose bsdf() "
                         "is not None, or a heightfield to render)")
    return dict(bsdf)


def render_reference(
    target,
    *,
    light_dir=(30.0, 0.0),
    view_dir=(30.0, 180.0),
    spp: int = DEFAULT_SPP,
    pixels: int = DEFAULT_PIXELS,
    tiles: int = DEFAULT_TILES,
    light_size_deg: float = DEFAULT_LIGHT_SIZE,
    max_depth: int = 2,
    bsdf: dict | None = None,
    seed: int = 0,
    variant: str = DEFAULT_VARIANT,
) -> np.ndarray:
    """Render what ``target``'s BRDF looks like, with the camera and light of :func:`render_heightfield`.

    Beckmann / GGX targets: a flat ``rectangle`` with :func:`reference_bsdf` (or with ``bsdf``,
    e.g. :data:`SMOOTH_CONDUCTOR`, when given; then ``target`` may be None). Heightfield targets
    (:class:`ndf2hf.targets.HeightfieldTarget`): the target heightfield rendered as by
    :func:`render_heightfield`, with its own boundary and ``dx``. Anything else raises ``ValueError``.

    Returns the radiance image, shape ``(pixels, pixels)``.
    """
    light_dir = _check_dir("light_dir", light_dir)
    view_dir = _check_dir("view_dir", view_dir)
    scene = _reference_scene(target, bsdf=bsdf, tiles=tiles, variant=variant, spp=spp, pixels=pixels,
                             light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    return scene.render(light_dir, view_dir)


# --- the BRDF grid ------------------------------------------------------------------------------
@dataclass(frozen=True)
class RenderPair:
    """One light / view pair: both images (``(pixels, pixels)``) and their means."""

    light_dir: tuple[float, float]
    view_dir: tuple[float, float]
    heightfield: np.ndarray
    reference: np.ndarray

    @property
    def heightfield_mean(self) -> float:
        return float(self.heightfield.mean())

    @property
    def reference_mean(self) -> float:
        return float(self.reference.mean())

    @property
    def rel_diff(self) -> float:
        """``(heightfield - reference) / reference``; 0 when both are 0, NaN when only the reference is."""
        hf, ref = self.heightfield_mean, self.reference_mean
        if ref > 0:
            return (hf - ref) / ref
        return 0.0 if hf == 0 else math.nan

    @property
    def label(self) -> str:
        (lt, lp), (vt, vp) = self.light_dir, self.view_dir
        return f"light ({lt:g}, {lp:g}) view ({vt:g}, {vp:g})"


def _check_directions(directions) -> list[tuple[tuple[float, float], tuple[float, float]]]:
    what = "directions must be a list of ((light_theta, light_phi), (view_theta, view_phi)) in degrees"
    pairs = []
    try:
        entries = list(directions)
    except TypeError:
        raise ValueError(f"{what}, got {directions!r}") from None
    for i, lv in enumerate(entries):
        try:
            light, view = lv
            pairs.append((_check_dir("light_dir", light), _check_dir("view_dir", view)))
        except (TypeError, ValueError) as e:
            raise ValueError(f"{what}; entry {i} ({lv!r}): {e}") from None
    if not pairs:
        raise ValueError(f"{what}; got none")
    return pairs


@dataclass(frozen=True)
class References:
    """``target``'s reference images for :func:`render_pairs`, rendered ahead of the heightfield's
    (:func:`render_references`: they depend on the target and the settings only, so a job renders
    them beside its solve). ``settings``: what they were rendered with; ``images``: one
    ``(pixels, pixels)`` array per direction pair."""

    settings: tuple
    images: tuple


def _reference_settings(target, pairs, tiles, variant, common) -> tuple:
    return (id(target), tuple(pairs), int(tiles), variant, tuple(sorted(common.items())))


def _reference_images(target, pairs, tiles, variant, common) -> References:
    """``target``'s reference scene rendered for every pair (:func:`render_references`,
    :func:`render_pairs`)."""
    ref = _reference_scene(target, bsdf=None, tiles=tiles, variant=variant, **common)
    return References(_reference_settings(target, pairs, tiles, variant, common),
                      tuple(ref.render(light, view) for light, view in pairs))


def render_references(target, *, directions=DEFAULT_DIRECTIONS, spp: int = DEFAULT_SPP,
                      pixels: int = DEFAULT_PIXELS, tiles: int = DEFAULT_TILES,
                      light_size_deg: float = DEFAULT_LIGHT_SIZE, max_depth: int = 2, seed: int = 0,
                      variant: str = DEFAULT_VARIANT) -> References:
    """``target``'s reference image for every pair of ``directions``, as :func:`render_pairs`
    renders them (pass the result as its ``references``; the pixels do not depend on the number
    of threads, see :func:`spare_core`)."""
    pairs = _check_directions(directions)
    if getattr(target, "name", None) != "heightfield":
        reference_bsdf(target)
    common = dict(spp=spp, pixels=pixels, light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    with _RENDER_LOCK:
        return _reference_images(target, pairs, tiles, variant, common)


#: Set while a solve runs beside this process's renders (:func:`spare_core`).
_SPARE = threading.Event()


def spare_core() -> None:
    """From now until :func:`release_core`, Mitsuba renders on one thread fewer than the job may
    use (:func:`ndf2hf.threads.max_threads`), leaving a core to a solve running meanwhile."""
    _spare(True)


def release_core() -> None:
    """The solve has ended: Mitsuba may use every thread of the job again."""
    _spare(False)


def _spare(on: bool) -> None:
    with _THREADS_LOCK:
        if on:
            _SPARE.set()
        else:
            _SPARE.clear()
        if "drjit" in sys.modules:  # else Mitsuba is not imported yet, and sets them itself
            _set_threads(_render_threads())


def _render_threads() -> int:
    from ndf2hf.threads import max_threads

    n = max_threads()
    return max(1, n - 1) if _SPARE.is_set() else n


def _set_threads(n: int) -> None:
    try:
        import drjit as dr

        if dr.thread_count() != n:
            dr.set_thread_count(n)
    except (ImportError, AttributeError):
        pass


def render_pairs(
    h,
    target,
    *,
    dx: float = 1.0,
    boundary: str = "open",
    directions=DEFAULT_DIRECTIONS,
    spp: int = DEFAULT_SPP,
    pixels: int = DEFAULT_PIXELS,
    tiles: int = DEFAULT_TILES,
    light_size_deg: float = DEFAULT_LIGHT_SIZE,
    max_depth: int = 2,
    seed: int = 0,
    variant: str = DEFAULT_VARIANT,
    references: References | None = None,
) -> list[RenderPair]:
    """Render ``h`` and ``target``'s reference for every ``(light_dir, view_dir)`` of ``directions``.

    Each scene is built once and re-aimed per pair. ``target``: Beckmann, GGX or heightfield (see
    :func:`render_reference`). ``references``: the reference images rendered ahead
    (:func:`render_references`), used when made for this target with these settings.
    """
    pairs = _check_directions(directions)
    if getattr(target, "name", None) != "heightfield":
        reference_bsdf(target)  # fails before any rendering, naming the kinds that work
    common = dict(spp=spp, pixels=pixels, light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    with _RENDER_LOCK:
        hf = _heightfield_scene(h, dx=dx, boundary=boundary, tiles=tiles, bsdf=None, variant=variant, **common)
        if references is None or references.settings != _reference_settings(target, pairs, tiles, variant, common):
            references = _reference_images(target, pairs, tiles, variant, common)
        return [RenderPair(light, view, hf.render(light, view), r)
                for (light, view), r in zip(pairs, references.images)]


def brdf_table(pairs):
    """A :class:`pandas.DataFrame` with :data:`BRDF_COLUMNS`, one row per pair (write it as brdf.csv).

    ``heightfield`` and ``reference`` are mean radiances; ``rel_diff`` is
    ``(heightfield - reference) / reference`` (see :attr:`RenderPair.rel_diff` for zeros).
    """
    import pandas as pd

    rows = [
        (p.light_dir[0], p.light_dir[1], p.view_dir[0], p.view_dir[1],
         p.heightfield_mean, p.reference_mean, p.rel_diff)
        for p in pairs
    ]
    return pd.DataFrame(rows, columns=list(BRDF_COLUMNS))


def brdf_grid(h, target, **kwargs):
    """``brdf_table(render_pairs(h, target, **kwargs))``: mean radiances and relative differences."""
    return brdf_table(render_pairs(h, target, **kwargs))


def brdf_rel_error(table) -> float:
    """Mean of ``|rel_diff|`` over the rows of a :func:`brdf_table` (NaN rows skipped; NaN if none)."""
    v = np.abs(np.asarray(table["rel_diff"], dtype=np.float64))
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def appearance_figure_data(h=None, target=None, *, pairs=None, select=FIGURE_DIRECTIONS, **kwargs) -> dict:
    """Image pairs for a side-by-side figure (heightfield render beside reference).

    Either pass ``pairs`` from :func:`render_pairs` (nothing is rendered again) or ``h`` and
    ``target`` (and :func:`render_pairs` keyword arguments) to render them. ``select`` picks pairs
    by index (out-of-range indices are skipped; None = all).

    Returns
    -------
    dict
        ``heightfield`` and ``reference``: lists of ``(pixels, pixels)`` arrays; ``labels``: one
        string per pair; ``heightfield_mean``, ``reference_mean``, ``rel_diff``: lists of floats;
        ``vmax``: a common display maximum (the 99th percentile over all images, at least the
        largest reference mean).
    """
    if pairs is None:
        if h is None or target is None:
            raise ValueError("appearance_figure_data needs pairs, or both h and target")
        pairs = render_pairs(h, target, **kwargs)
    pairs = list(pairs)
    if select is not None:
        pairs = [pairs[i] for i in select if -len(pairs) <= i < len(pairs)] or pairs
    imgs = [p.heightfield for p in pairs] + [p.reference for p in pairs]
    vmax = display_max(imgs, floor=max(p.reference_mean for p in pairs))
    return {
        "heightfield": [p.heightfield for p in pairs],
        "reference": [p.reference for p in pairs],
        "labels": [p.label for p in pairs],
        "heightfield_mean": [p.heightfield_mean for p in pairs],
        "reference_mean": [p.reference_mean for p in pairs],
        "rel_diff": [p.rel_diff for p in pairs],
        "vmax": vmax,
    }


# --- report-time renders --------------------------------------------------------------------------
#: Renders made by the report (:mod:`pipelines.report_figures`) for the few surfaces it shows, at
#: least this many pixels per side (the per-run ``appearance.png`` stays at :data:`DEFAULT_PIXELS`).
REPORT_PIXELS = 128
#: Samples per pixel of the report's renders of fine heightfields (:func:`surface_spp` takes a
#: quarter for coarse ones, :func:`reference_spp` for the flat reference): with it a 256^2 surface at 128 px has
#: a :func:`pixel_noise` of about 0.4 % (0.6 % at 512^2, 1.2 % at 1024^2, where a pixel sees 8 x 8
#: cells), 16 spp about 3.5 % (tests/test_report_renders.py measures both sides of NOISE_FREE).
REPORT_SPP = 256
#: The pairs the report renders: the 30-degree mirror configuration and the off-specular one.
REPORT_DIRECTIONS = (DEFAULT_DIRECTIONS[1], DEFAULT_DIRECTIONS[4])
#: The :func:`pixel_noise` below which a render counts as noise-free to the eye: 1 % of the display
#: range (about 2.5 of 255 grey levels).
NOISE_FREE = 0.01


def display_max(images, floor: float = 0.0) -> float:
    """The display maximum of images shown on one grey scale: the 99th percentile of all their
    pixels (a few glints may saturate), at least ``floor``."""
    values = np.concatenate([np.asarray(i, dtype=np.float64).ravel() for i in images])
    return max(float(np.percentile(values, 99.0)), float(floor), 1e-12)


def pixel_noise(a, b, vmax: float | None = None) -> float:
    """The sampling noise of a render, from two renders ``a``, ``b`` of one scene with independent
    seeds: the RMS over the pixels of ``(a - b) / sqrt(2)`` (an estimate of one render's per-pixel
    standard deviation), relative to ``vmax`` (default :func:`display_max` of both)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    vmax = display_max([a, b]) if vmax is None else float(vmax)
    return float(np.sqrt(np.mean((a - b) ** 2) / 2.0)) / vmax


def surface_spp(shape, pixels: int, spp: int) -> int:
    """Samples per pixel for a heightfield of ``shape`` rendered at ``pixels`` per side, given
    ``spp`` for fine surfaces: a quarter of it (at least 1) when a pixel sees at most half a cell
    per side, so few facet edges (at 128 px and 64 spp, :func:`pixel_noise` is about 0.3 % for 8^2
    and 0.7 % for 64^2 surfaces, against 1.4 % for 256^2)."""
    cells = max(int(n) for n in shape)
    return max(1, int(spp) // 4) if 2 * cells <= int(pixels) else int(spp)


def reference_spp(spp: int) -> int:
    """Samples per pixel for a flat reference beside heightfield renders at ``spp``: a quarter (at
    least 1). The plane has no facet edges, only the BRDF's sampling noise: at a quarter of
    :data:`REPORT_SPP` its :func:`pixel_noise` is about 0.4 % of its mean radiance."""
    return max(1, int(spp) // 4)


def render_views(h, *, dx: float = 1.0, boundary: str = "open", directions=REPORT_DIRECTIONS,
                 spp: int = REPORT_SPP, pixels: int = REPORT_PIXELS, tiles: int = DEFAULT_TILES,
                 light_size_deg: float = DEFAULT_LIGHT_SIZE, max_depth: int = 2, seed: int = 0,
                 variant: str = DEFAULT_VARIANT) -> list[np.ndarray]:
    """:func:`render_heightfield` for every ``(light_dir, view_dir)`` of ``directions``, the scene
    built once and re-aimed; one ``(pixels, pixels)`` image per pair."""
    pairs = _check_directions(directions)
    scene = _heightfield_scene(h, dx=dx, boundary=boundary, tiles=tiles, bsdf=None, variant=variant, spp=spp,
                               pixels=pixels, light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    return [scene.render(light, view) for light, view in pairs]


def render_reference_views(target, *, directions=REPORT_DIRECTIONS, spp: int = REPORT_SPP,
                           pixels: int = REPORT_PIXELS, tiles: int = DEFAULT_TILES,
                           light_size_deg: float = DEFAULT_LIGHT_SIZE, max_depth: int = 2, seed: int = 0,
                           variant: str = DEFAULT_VARIANT) -> list[np.ndarray]:
    """:func:`render_reference` for every pair of ``directions`` (one scene, re-aimed)."""
    pairs = _check_directions(directions)
    if getattr(target, "name", None) != "heightfield":
        reference_bsdf(target)  # fails before any rendering, naming the kinds that work
    scene = _reference_scene(target, bsdf=None, tiles=tiles, variant=variant, spp=spp, pixels=pixels,
                             light_size_deg=light_size_deg, max_depth=max_depth, seed=seed)
    return [scene.render(light, view) for light, view in pairs]
