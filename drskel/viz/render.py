"""Preview renders of a 3D signed distance field with a Mitsuba 3 integrator that sphere-traces it.

Mitsuba supplies the camera, film, sampler and image output; :class:`SDFIntegrator` (a
``mi.SamplingIntegrator`` registered as ``"drskel_sdf"``) intersects each camera ray with the
field's box ``[-1, 1]^3`` (slab test) and marches it in one symbolic ``dr.while_loop``,
``t += step_scale * max(u, epsilon)``, until ``u < epsilon``, the ray leaves the box or
``max_steps`` is reached. The field -- a network included -- is evaluated inside the loop, so the
whole image is one kernel.

Shading is a clear preview, not physics: ``albedo * (ambient + diffuse * max(n.l, 0) + headlight
* max(n.v, 0)) + rim * (1 - max(n.v, 0))^rim_power`` with ``n`` the normalised field gradient,
``v`` the direction to the camera and ``l`` a light fixed in the *camera* frame (so every view is
lit). Missed rays get the background colour and alpha 0.

All parameters (camera, tracing, shading) are data: ``scenes/sdf_default.json``, read by
:func:`load_settings`. Rendering happens in the field's own frame (the unit box of a fitted
field; its ``normalization`` is not undone).
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from pathlib import Path
from typing import Sequence

import drjit as dr
import numpy as np

from drskel.errors import InputError
from drskel.io.images import rgb_channels, write_exr, write_png
from drskel.runtime import backend

log = logging.getLogger(__name__)

#: The default scene data (camera, tracing and shading parameters).
DEFAULT_SETTINGS = Path(__file__).resolve().parent / "scenes" / "sdf_default.json"

#: The field's domain: rays are traced inside this box only.
UNIT_BOX = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))

#: Extra channels the integrator writes after R, G, B, A.
AOV_NAMES = ("depth", "normal.x", "normal.y", "normal.z")

_SECTIONS = {
    "camera": ("fov", "margin", "up", "seed"),
    "tracing": ("max_steps", "epsilon", "step_scale"),
    "shading": ("background", "albedo", "ambient", "diffuse", "light_direction", "headlight", "rim", "rim_power"),
}


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Camera, tracing and shading parameters of a preview render (see ``scenes/sdf_default.json``).

    Attributes
    ----------
    fov : float
        Horizontal field of view of the perspective camera, degrees.
    margin : float
        The camera stands ``margin`` times farther than the distance at which the framed box's
        bounding sphere exactly fills the field of view (>= 1).
    up : tuple of 3 float
        World up vector of the camera (field frame).
    seed : int
        Seed of Mitsuba's ``independent`` sampler (pixel jitter); same seed, same image.
    max_steps : int
        Sphere-tracing steps per ray.
    epsilon : float
        Hit threshold on ``u`` and minimal step, field-frame units.
    step_scale : float
        Step multiplier in (0, 1]; below 1 for fields that overestimate the distance.
    background : tuple of 3 float
        Linear RGB of rays that miss.
    albedo : tuple of 3 float
        Linear RGB surface colour.
    ambient, diffuse, headlight, rim : float
        Weights of the shading terms (module docstring).
    light_direction : tuple of 3 float
        Direction towards the light in the camera frame (right, up, towards the viewer).
    rim_power : float
        Exponent of the rim term.
    """

    fov: float
    margin: float
    up: tuple[float, float, float]
    seed: int
    max_steps: int
    epsilon: float
    step_scale: float
    background: tuple[float, float, float]
    albedo: tuple[float, float, float]
    ambient: float
    diffuse: float
    light_direction: tuple[float, float, float]
    headlight: float
    rim: float
    rim_power: float

    def __post_init__(self):
        if not 0.0 < self.fov < 180.0:
            raise InputError(f"fov: expected degrees in (0, 180), got {self.fov}")
        if self.margin < 1.0:
            raise InputError(f"margin: expected >= 1 (1 fits the box exactly), got {self.margin}")
        if self.max_steps < 1 or self.epsilon <= 0.0 or not 0.0 < self.step_scale <= 1.0:
            raise InputError(
                f"tracing: expected max_steps >= 1, epsilon > 0 and step_scale in (0, 1], got "
                f"{self.max_steps}, {self.epsilon}, {self.step_scale}"
            )
        for name in ("up", "background", "albedo", "light_direction"):
            if len(getattr(self, name)) != 3:
                raise InputError(f"{name}: expected 3 numbers, got {getattr(self, name)!r}")


def load_settings(path: str | Path = DEFAULT_SETTINGS) -> RenderSettings:
    """Read :class:`RenderSettings` from a JSON file with sections ``camera``, ``tracing``, ``shading``."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as error:
        raise InputError(f"{path}: cannot read render settings ({error}); expected JSON like {DEFAULT_SETTINGS}") from None
    values = {}
    for section, keys in _SECTIONS.items():
        given = data.get(section, {})
        if set(given) != set(keys):
            raise InputError(
                f"{path}: section {section!r} expected keys {sorted(keys)}, got {sorted(given)}; "
                f"copy the missing ones from {DEFAULT_SETTINGS}"
            )
        values.update({key: tuple(value) if isinstance(value, list) else value for key, value in given.items()})
    return RenderSettings(**values)


@dataclasses.dataclass(frozen=True)
class SDFImage:
    """A render and its per-pixel layers (film rows top to bottom, image frame).

    Attributes
    ----------
    color : numpy.ndarray
        (H, W, 3) float32, linear RGB radiance (background where rays miss).
    alpha : numpy.ndarray
        (H, W) float32 in [0, 1], the fraction of the pixel's samples that hit the surface.
    depth : numpy.ndarray
        (H, W) float32, distance along the ray to the hit in field-frame units (0 on a miss,
        averaged over the pixel's samples).
    normal : numpy.ndarray
        (H, W, 3) float32, unit field gradient at the hit in the field frame (0 on a miss).
    """

    color: np.ndarray
    alpha: np.ndarray
    depth: np.ndarray
    normal: np.ndarray


#: Fields handed to ``"drskel_sdf"`` integrators by name (a Python object cannot travel in props).
FIELDS: dict = {}

_REGISTERED_VARIANTS: set = set()
_CLASSES: dict = {}


def _mitsuba():
    """The ``mitsuba`` module in drskel's variant, with ``"drskel_sdf"`` registered for it."""
    mi = backend.set_mitsuba_variant()
    if mi.variant() not in _REGISTERED_VARIANTS:
        mi.register_integrator("drskel_sdf", lambda props: _integrator_class(mi)(props))
        _REGISTERED_VARIANTS.add(mi.variant())
    return mi


def _integrator_class(mi):
    """The integrator class of the active Mitsuba variant (Mitsuba's base class depends on it)."""
    variant = mi.variant()
    if variant not in _CLASSES:

        class SDFIntegrator(mi.SamplingIntegrator):
            """Sphere tracer of ``FIELDS[props["field"]]`` in the box ``[lo, hi]``.

            Props: ``field`` (str), ``lo``/``hi`` (3-vectors), ``max_steps``, ``epsilon``,
            ``step_scale``, ``background``/``albedo`` (3-vectors), ``light_direction``
            (world frame, 3-vector), ``ambient``, ``diffuse``, ``headlight``, ``rim``, ``rim_power``.
            """

            def __init__(self, props):
                super().__init__(props)
                name = props.get("field")
                if name not in FIELDS:
                    raise InputError(f"field: {name!r} is not in drskel.viz.render.FIELDS; register the field there first")
                self.field = FIELDS[name]
                self.lo, self.hi = _prop_vector(props, "lo"), _prop_vector(props, "hi")
                self.background, self.albedo = _prop_vector(props, "background"), _prop_vector(props, "albedo")
                self.light = tuple(float(c) for c in _unit(_prop_vector(props, "light_direction")))
                self.max_steps = int(props.get("max_steps"))
                self.scalars = {
                    key: float(props.get(key))
                    for key in ("epsilon", "step_scale", "ambient", "diffuse", "headlight", "rim", "rim_power")
                }

            def aov_names(self):
                return list(AOV_NAMES)

            def sample(self, scene, sampler, ray, medium=None, active=True):
                t, hit, grad = self.trace(ray, active)
                normal = dr.normalize(mi.Vector3f(grad[0], grad[1], grad[2]))
                normal = dr.select(hit, normal, mi.Vector3f(0.0))
                color = dr.select(hit, self.shade(normal, ray.d), mi.Color3f(*self.background))
                depth = dr.select(hit, t, 0.0)
                return color, hit, [depth, normal.x, normal.y, normal.z]

            def trace(self, ray, active):
                """Sphere-trace ``ray`` inside the box: (t, hit mask, field gradient at the hit)."""
                s = self.scalars
                point = backend.current().array_type(3)
                inv = dr.rcp(ray.d)
                near = (mi.Vector3f(*self.lo) - ray.o) * inv
                far = (mi.Vector3f(*self.hi) - ray.o) * inv
                t_near = dr.maximum(dr.max(dr.minimum(near, far)), 0.0)
                t_far = dr.min(dr.maximum(near, far))
                marching = mi.Bool(active) & (t_far > t_near)
                t = mi.Float(t_near)
                hit = mi.Bool(False)
                grad = point(0.0)
                steps = mi.UInt32(0)

                def cond(t, hit, grad, steps, marching):
                    return marching

                def body(t, hit, grad, steps, marching):
                    p = ray.o + t * ray.d
                    u, grad = self.field.eval_dr(point(p.x, p.y, p.z))
                    hit = u < s["epsilon"]
                    t = dr.select(hit, t, t + s["step_scale"] * dr.maximum(u, s["epsilon"]))
                    steps += 1
                    marching = ~hit & (t <= t_far) & (steps < self.max_steps)
                    return t, hit, grad, steps, marching

                t, hit, grad, _, _ = dr.while_loop(
                    (t, hit, grad, steps, marching), cond, body, labels=("t", "hit", "grad", "steps", "marching")
                )
                return t, hit, grad

            def shade(self, normal, direction):
                s = self.scalars
                facing = dr.maximum(-dr.dot(normal, direction), 0.0)
                lambert = dr.maximum(dr.dot(normal, mi.Vector3f(*self.light)), 0.0)
                light = s["ambient"] + s["diffuse"] * lambert + s["headlight"] * facing
                return mi.Color3f(*self.albedo) * light + s["rim"] * dr.power(1.0 - facing, s["rim_power"])

        _CLASSES[variant] = SDFIntegrator
    return _CLASSES[variant]


def _prop_vector(props, key: str) -> tuple[float, float, float]:
    return tuple(float(c) for c in props.get(key))


def _unit(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    norm = np.linalg.norm(v)
    if norm == 0.0:
        raise InputError(f"expected a non-zero direction, got {tuple(v)}")
    return v / norm


@dataclasses.dataclass(frozen=True)
class Camera:
    """A perspective camera framing a box, in the field frame.

    Attributes
    ----------
    origin, target, up : numpy.ndarray
        (3,) float64; ``up`` is orthogonal to the viewing direction, unit length.
    fov : float
        Horizontal field of view, degrees.
    """

    origin: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.origin - self.target))

    def to_world(self, direction_camera: Sequence[float]) -> np.ndarray:
        """(right, up, towards-viewer) components -> (3,) unit world direction."""
        back = _unit(self.origin - self.target)
        right = np.cross(self.up, back)
        return _unit(np.asarray(direction_camera, np.float64) @ np.stack([right, self.up, back]))


def frame_camera(
    view_direction: Sequence[float], settings: RenderSettings, bounds=UNIT_BOX, aspect: float = 1.0
) -> Camera:
    """The camera looking at the centre of ``bounds`` from ``view_direction`` so that it fits the view.

    ``bounds`` = (lo, hi), each 3 floats; the box's bounding sphere fits the narrower of the
    horizontal field of view and the vertical one (``aspect`` = width / height), times ``margin``.
    """
    lo, hi = (np.asarray(b, np.float64) for b in bounds)
    if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
        raise InputError(f"bounds: expected (lo, hi) with 3 coordinates each and lo < hi, got {bounds!r}")
    back = _unit(view_direction)
    up = np.asarray(settings.up, np.float64)
    if np.linalg.norm(np.cross(up, back)) < 1e-6:
        up = np.array([0.0, 1.0, 0.0]) if abs(back[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    up = _unit(up - (up @ back) * back)
    half_x = math.radians(settings.fov) / 2.0
    half = min(half_x, math.atan(math.tan(half_x) / aspect))
    radius = float(np.linalg.norm(hi - lo)) / 2.0
    center = (lo + hi) / 2.0
    return Camera(origin=center + back * settings.margin * radius / math.sin(half), target=center, up=up, fov=settings.fov)


def camera_sensor(mi, view_direction: Sequence[float], settings: RenderSettings, bounds, size: tuple[int, int], spp: int):
    """The camera of :func:`frame_camera` and the Mitsuba ``perspective`` sensor that looks through it.

    One helper for every render (the sphere-traced field here, Mitsuba's shapes in
    :mod:`drskel.viz.figures`), so that their pixels line up.

    Returns
    -------
    (Camera, dict)
        The camera and the sensor's ``mi.load_dict`` entry: horizontal ``settings.fov``, an RGBA
        ``hdrfilm`` of ``size`` = (width, height) with a box filter, an ``independent`` sampler of
        ``spp`` samples seeded with ``settings.seed``.
    """
    width, height = (int(n) for n in size)
    if width < 1 or height < 1 or spp < 1:
        raise InputError(f"size and spp: expected positive integers, got size={size!r}, spp={spp!r}")
    camera = frame_camera(view_direction, settings, bounds, width / height)
    sensor = {
        "type": "perspective",
        "fov": settings.fov,
        "fov_axis": "x",
        "near_clip": 1e-3,
        "far_clip": 2.0 * camera.distance + 4.0,
        "to_world": mi.ScalarTransform4f().look_at(
            origin=camera.origin.tolist(), target=camera.target.tolist(), up=camera.up.tolist()
        ),
        "film": {"type": "hdrfilm", "width": width, "height": height, "pixel_format": "rgba", "rfilter": {"type": "box"}},
        "sampler": {"type": "independent", "sample_count": spp, "seed": settings.seed},
    }
    return camera, sensor


def render_layers(
    field,
    view_direction: Sequence[float] = (1.0, 0.8, 0.6),
    size: tuple[int, int] = (256, 256),
    spp: int = 1,
    settings: RenderSettings | None = None,
    bounds=UNIT_BOX,
) -> SDFImage:
    """Render a 3D field with :class:`SDFIntegrator`; returns colour and the hit/depth/normal layers.

    Parameters
    ----------
    field : SDF
        A 3D field of :mod:`drskel.fields.analytic`'s protocol, in its own frame (rays stay in ``[-1, 1]^3``).
    view_direction : 3 floats
        Direction from the framed box's centre towards the camera, field frame.
    size : (int, int)
        Film (width, height) in pixels.
    spp : int
        Samples per pixel (jittered in the pixel, box filter).
    settings : RenderSettings, optional
        Default: :func:`load_settings` of ``scenes/sdf_default.json``.
    bounds : (lo, hi)
        The box the camera frames (e.g. the shape's bounding box); default the unit box.
    """
    if getattr(field, "dim", None) != 3:
        raise InputError(f"field: expected a 3D field, got dim={getattr(field, 'dim', None)!r}")
    settings = load_settings() if settings is None else settings
    mi = _mitsuba()
    camera, sensor = camera_sensor(mi, view_direction, settings, bounds, size, spp)
    scene = mi.load_dict({"type": "scene", "sensor": sensor})
    key = f"render-{id(field)}"
    FIELDS[key] = field
    try:
        integrator = mi.load_dict(
            {
                "type": "drskel_sdf",
                "field": key,
                "lo": mi.ScalarVector3f(UNIT_BOX[0]),
                "hi": mi.ScalarVector3f(UNIT_BOX[1]),
                "light_direction": mi.ScalarVector3f(camera.to_world(settings.light_direction)),
                **{name: mi.ScalarVector3f(getattr(settings, name)) for name in ("background", "albedo")},
                **{
                    name: getattr(settings, name)
                    for name in _SECTIONS["tracing"] + ("ambient", "diffuse", "headlight", "rim", "rim_power")
                },
            }
        )
    finally:
        del FIELDS[key]
    channels = mi.render(scene, integrator=integrator, seed=settings.seed).numpy()
    film = sensor["film"]
    log.info("rendered %dx%d, %d spp, field %s", film["width"], film["height"], spp, type(field).__name__)
    return SDFImage(
        color=np.ascontiguousarray(channels[..., :3], np.float32),
        alpha=np.ascontiguousarray(channels[..., 3], np.float32),
        depth=np.ascontiguousarray(channels[..., 4], np.float32),
        normal=np.ascontiguousarray(channels[..., 5:8], np.float32),
    )


def render_sdf(
    field,
    view_direction: Sequence[float] = (1.0, 0.8, 0.6),
    size: tuple[int, int] = (256, 256),
    spp: int = 1,
    settings: RenderSettings | None = None,
    bounds=UNIT_BOX,
) -> np.ndarray:
    """(H, W, 3) float32 linear RGB preview of a 3D field (:func:`render_layers`' colour)."""
    return render_layers(field, view_direction, size, spp, settings, bounds).color


#: The three views of every run's surface renders: oblique, side, top (directions towards the camera).
SURFACE_VIEWS = ((1.0, 0.8, 0.6), (0.0, -1.0, 0.25), (0.0, 0.0, 1.0))


def write_surface_renders(folder: str | Path, field, bounds, size: tuple[int, int] = (512, 512)) -> list[np.ndarray]:
    """Render ``field``'s zero level set from :data:`SURFACE_VIEWS`, framed by ``bounds`` (unit-box frame).

    Writes ``surface_<k>.png`` (sRGB) and ``surface_<k>.exr`` (raw radiance) for k = 1, 2, 3;
    returns the images, (H, W, 3) float32 linear RGB.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    images = []
    for k, view in enumerate(SURFACE_VIEWS, start=1):
        image = render_sdf(field, view_direction=view, size=size, bounds=bounds)
        write_png(folder / f"surface_{k}.png", image)
        write_exr(folder / f"surface_{k}.exr", rgb_channels(image))
        images.append(image)
    log.info("wrote %d surface renders to %s", len(SURFACE_VIEWS), folder)
    return images
