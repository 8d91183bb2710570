"""The scene description the core renders: plain NumPy arrays, saved to one ``.npz``.

Conventions (see docs/scene.md):
- World space is Blender's: metres, right-handed, Z up. Colours are linear RGB.
- Motion is sampled at ``M`` keys uniformly spaced over the open shutter, key k at
  shutter time t_k = k / (M - 1) (t in [0, 1]); ``M == 1`` means a still scene.
- Mesh vertices are stored in object space per key (``positions`` (M, V, 3)); an object's
  object-to-world transform per key is ``object_xform`` (O, M, 4, 4). A rigidly moving object has
  identical positions across keys and varying transforms; a deforming one has varying positions.
- The camera looks down its local -Z with +Y up (Blender's camera convention).
- Images are row 0 = top (EXR order).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

SCENE_VERSION = 1

LIGHT_RECT, LIGHT_DISK, LIGHT_POINT, LIGHT_SPOT, LIGHT_SUN = range(5)
LIGHT_TYPE_NAMES = ("rect", "disk", "point", "spot", "sun")
FIT_AUTO, FIT_HORIZONTAL, FIT_VERTICAL = range(3)


class SceneError(ValueError):
    """A scene field is missing, has the wrong shape or dtype, or holds invalid values."""


@dataclass
class Scene:
    """A renderable scene. Every array field is listed in ``_SPEC`` with its shape and dtype.

    Geometry (T triangles, V vertices, O objects, M motion keys):
        positions      (M, V, 3) float32  object-space vertex positions per key
        tri_vertices   (T, 3) int32       vertex indices
        corner_normals (T, 3, 3) float32  object-space shading normals per corner (key 0)
        corner_uvs     (T, 3, 2) float32  UVs per corner (zeros when the mesh has none)
        tri_material   (T,) int32         material index
        tri_object     (T,) int32         object index, non-decreasing
        object_xform   (O, M, 4, 4) float64  object-to-world per key
        object_names   (O,) str
    Materials (Mt): BSDF = (1 - specular_weight) * Lambert(diffuse) + specular_weight * GGX(specular,
    roughness); roughness 0 is a perfect mirror. Textures multiply the colour they replace.
        mat_diffuse (Mt, 3), mat_diffuse_tex (Mt,) int32 (-1: none), mat_specular (Mt, 3),
        mat_roughness (Mt,) (alpha = roughness^2), mat_specular_weight (Mt,) in [0, 1],
        mat_emission (Mt, 3) emitted radiance (W m^-2 sr^-1, Blender colour * strength),
        mat_names (Mt,) str
    Textures (X images, linear RGB, row 0 = top, u right, v up as Blender's UVs):
        tex_pixels (P, 3) float32 all images' texels concatenated, tex_offset (X,) int64,
        tex_shape (X, 2) int64 (height, width)
    Lights (L, each possibly moving; emit along local -Z for rect/disk/spot/sun):
        light_type (L,) int32 (LIGHT_*), light_xform (L, M, 4, 4) light-to-world,
        light_color (L, 3): rect/disk radiance (W m^-2 sr^-1); point/spot intensity (W sr^-1);
            sun irradiance (W m^-2) on a plane facing it,
        light_size (L, 2): rect (size_x, size_y) m; disk (diameter_x, diameter_y) m;
            point/spot (radius, 0) m; sun (angular diameter rad, 0),
        light_spot (L, 2): spot (half-angle rad, blend in [0, 1]); zeros otherwise
    World: world_color (3,) radiance; world_tex int (-1: none) equirectangular texture index
        multiplied by world_color (Blender's mapping: -Y at the image centre... see docs/scene.md).
    Camera (keys over the shutter):
        cam_xform (M, 4, 4) camera-to-world, cam_lens_mm, cam_sensor_mm (2,) (width, height),
        cam_sensor_fit (FIT_*), cam_shift (2,) in units of the larger image side,
        cam_aperture_radius (m, 0 = pinhole), cam_focus_distance (m, camera-space depth),
        cam_blades (0 = round), cam_blade_rotation (rad), cam_aperture_ratio, cam_clip (2,)
    Shutter and image:
        shutter_curve (K,) float64 >= 0: weight of shutter time over [0, 1] at K uniform points
            (box = [1, 1]); only meaningful when M > 1.
        resolution (2,) int64 (width, height) in pixels, pixel_aspect (x / y)
    """

    positions: np.ndarray
    tri_vertices: np.ndarray
    corner_normals: np.ndarray
    corner_uvs: np.ndarray
    tri_material: np.ndarray
    tri_object: np.ndarray
    object_xform: np.ndarray
    object_names: np.ndarray
    mat_diffuse: np.ndarray
    mat_diffuse_tex: np.ndarray
    mat_specular: np.ndarray
    mat_roughness: np.ndarray
    mat_specular_weight: np.ndarray
    mat_emission: np.ndarray
    mat_names: np.ndarray
    tex_pixels: np.ndarray
    tex_offset: np.ndarray
    tex_shape: np.ndarray
    light_type: np.ndarray
    light_xform: np.ndarray
    light_color: np.ndarray
    light_size: np.ndarray
    light_spot: np.ndarray
    world_color: np.ndarray
    world_tex: int
    cam_xform: np.ndarray
    cam_lens_mm: float
    cam_sensor_mm: np.ndarray
    cam_sensor_fit: int
    cam_shift: np.ndarray
    cam_aperture_radius: float
    cam_focus_distance: float
    cam_blades: int
    cam_blade_rotation: float
    cam_aperture_ratio: float
    cam_clip: np.ndarray
    shutter_curve: np.ndarray
    resolution: np.ndarray
    pixel_aspect: float = 1.0
    warnings: list = field(default_factory=list)  # exporter messages, not saved

    # ---- derived facts -------------------------------------------------------------------
    @property
    def motion_keys(self) -> int:
        """Number of motion keys M (1 for a still scene)."""
        return int(self.positions.shape[0])

    @property
    def n_triangles(self) -> int:
        return int(self.tri_vertices.shape[0])

    @property
    def has_lens(self) -> bool:
        """True when the camera integrates over a finite aperture (lens dimensions active)."""
        return float(self.cam_aperture_radius) > 0.0

    @property
    def has_motion(self) -> bool:
        """True when anything (object, vertex, light, camera) moves across the open shutter."""
        if self.motion_keys < 2:
            return False
        return not (
            np.all(self.positions == self.positions[:1])
            and np.all(self.object_xform == self.object_xform[:, :1])
            and np.all(self.light_xform == self.light_xform[:, :1])
            and np.all(self.cam_xform == self.cam_xform[:1])
        )

    def active_dims(self) -> np.ndarray:
        """Boolean mask over (x, y, u, v, t) of the dimensions the image integrates over."""
        return np.array([True, True, self.has_lens, self.has_lens, self.has_motion])

    def texture(self, index: int) -> np.ndarray:
        """Texture ``index`` as an (H, W, 3) float32 view."""
        h, w = (int(s) for s in self.tex_shape[index])
        o = int(self.tex_offset[index])
        return self.tex_pixels[o:o + h * w].reshape(h, w, 3)

    # ---- persistence ------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the scene to one ``.npz`` (uncompressed) with a ``version`` field."""
        validate(self)
        arrays = {f: np.asarray(getattr(self, f)) for f in _SPEC}
        np.savez(path, version=np.int64(SCENE_VERSION), **arrays)

    @classmethod
    def load(cls, path) -> "Scene":
        """Read a scene written by ``save``; raise ``SceneError`` naming the bad field."""
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:  # zip, pickle or I/O errors: say what the file is not
            raise SceneError(f"{path}: not a covblur scene file ({exc})") from exc
        with data:
            if "version" not in data:
                raise SceneError(f"{path}: no 'version' field: not a covblur scene file")
            version = int(data["version"])
            if version != SCENE_VERSION:
                raise SceneError(f"{path}: scene version {version}, this covblur reads {SCENE_VERSION}")
            missing = [f for f in _SPEC if f not in data]
            if missing:
                raise SceneError(f"{path}: missing field(s) {', '.join(missing)}")
            kwargs = {}
            for name, (_, kind) in _SPEC.items():
                value = data[name]
                kwargs[name] = value.item() if kind in ("int", "float") else value
        scene = cls(**kwargs)
        validate(scene)
        return scene

    def replace(self, **changes) -> "Scene":
        """A copy with some fields changed (arrays are shared, not copied)."""
        return dataclasses.replace(self, **changes)


# field -> (shape with symbolic dims, kind). Kinds: float32/float64/int32/int64/str arrays, or
# "int"/"float" scalars. Symbols are bound on first use and must agree across fields.
_SPEC = {
    "positions": (("M", "V", 3), "float32"),
    "tri_vertices": (("T", 3), "int32"),
    "corner_normals": (("T", 3, 3), "float32"),
    "corner_uvs": (("T", 3, 2), "float32"),
    "tri_material": (("T",), "int32"),
    "tri_object": (("T",), "int32"),
    "object_xform": (("O", "M", 4, 4), "float64"),
    "object_names": (("O",), "str"),
    "mat_diffuse": (("Mt", 3), "float32"),
    "mat_diffuse_tex": (("Mt",), "int32"),
    "mat_specular": (("Mt", 3), "float32"),
    "mat_roughness": (("Mt",), "float32"),
    "mat_specular_weight": (("Mt",), "float32"),
    "mat_emission": (("Mt", 3), "float32"),
    "mat_names": (("Mt",), "str"),
    "tex_pixels": (("P", 3), "float32"),
    "tex_offset": (("X",), "int64"),
    "tex_shape": (("X", 2), "int64"),
    "light_type": (("L",), "int32"),
    "light_xform": (("L", "M", 4, 4), "float64"),
    "light_color": (("L", 3), "float32"),
    "light_size": (("L", 2), "float32"),
    "light_spot": (("L", 2), "float32"),
    "world_color": ((3,), "float32"),
    "world_tex": ((), "int"),
    "cam_xform": (("M", 4, 4), "float64"),
    "cam_lens_mm": ((), "float"),
    "cam_sensor_mm": ((2,), "float64"),
    "cam_sensor_fit": ((), "int"),
    "cam_shift": ((2,), "float64"),
    "cam_aperture_radius": ((), "float"),
    "cam_focus_distance": ((), "float"),
    "cam_blades": ((), "int"),
    "cam_blade_rotation": ((), "float"),
    "cam_aperture_ratio": ((), "float"),
    "cam_clip": ((2,), "float64"),
    "shutter_curve": (("K",), "float64"),
    "resolution": ((2,), "int64"),
    "pixel_aspect": ((), "float"),
}


def validate(scene: Scene) -> None:
    """Check shapes, dtypes and index ranges of every field; raise ``SceneError`` naming it.

    Values that can be rendered around (NaN vertices, zero-area triangles) are not errors here:
    the tracer drops such triangles and the exporter reports them.
    """
    dims: dict[str, int] = {}
    for name, (shape, kind) in _SPEC.items():
        value = getattr(scene, name)
        if kind in ("int", "float"):
            try:
                number = float(value)
            except (TypeError, ValueError):
                raise SceneError(f"field '{name}': expected a number, got {value!r}") from None
            if not np.isfinite(number):
                raise SceneError(f"field '{name}': must be finite, got {number}")
            continue
        arr = np.asarray(value)
        if kind == "str":
            if arr.dtype.kind not in "US":
                raise SceneError(f"field '{name}': expected strings, got dtype {arr.dtype}")
        elif arr.dtype != np.dtype(kind):
            raise SceneError(f"field '{name}': expected dtype {kind}, got {arr.dtype}")
        if arr.ndim != len(shape):
            raise SceneError(f"field '{name}': expected {len(shape)} dimensions, got shape {arr.shape}")
        for axis, (want, got) in enumerate(zip(shape, arr.shape)):
            if isinstance(want, int):
                if got != want:
                    raise SceneError(f"field '{name}': axis {axis} must be {want}, got shape {arr.shape}")
            elif dims.setdefault(want, got) != got:
                raise SceneError(f"field '{name}': axis {axis} is {got}, other fields say {want}={dims[want]}")
    _check_ranges(scene, dims)


def _check_ranges(scene: Scene, dims: dict) -> None:
    def bad(name, msg):
        raise SceneError(f"field '{name}': {msg}")

    if dims["M"] < 1:
        bad("positions", "needs at least one motion key")
    if scene.tri_vertices.size and (scene.tri_vertices.min() < 0 or scene.tri_vertices.max() >= dims["V"]):
        bad("tri_vertices", f"indices must lie in [0, {dims['V']})")
    if scene.tri_material.size and (scene.tri_material.min() < 0 or scene.tri_material.max() >= dims["Mt"]):
        bad("tri_material", f"indices must lie in [0, {dims['Mt']})")
    if scene.tri_object.size:
        if scene.tri_object.min() < 0 or scene.tri_object.max() >= dims["O"]:
            bad("tri_object", f"indices must lie in [0, {dims['O']})")
        if np.any(np.diff(scene.tri_object) < 0):
            bad("tri_object", "triangles must be grouped by object (non-decreasing)")
    tex_ok = (scene.mat_diffuse_tex >= -1) & (scene.mat_diffuse_tex < dims["X"])
    if not np.all(tex_ok):
        bad("mat_diffuse_tex", f"indices must be -1 or lie in [0, {dims['X']})")
    if not -1 <= int(scene.world_tex) < dims["X"]:
        bad("world_tex", f"must be -1 or lie in [0, {dims['X']})")
    if dims["X"]:
        ends = scene.tex_offset + scene.tex_shape[:, 0] * scene.tex_shape[:, 1]
        if np.any(scene.tex_shape < 1) or np.any(scene.tex_offset < 0) or ends.max() > dims["P"]:
            bad("tex_shape", "texture extents must be positive and lie inside tex_pixels")
    if scene.light_type.size and (scene.light_type.min() < 0 or scene.light_type.max() > LIGHT_SUN):
        bad("light_type", f"must be one of {LIGHT_TYPE_NAMES}")
    for name in ("mat_diffuse", "mat_specular", "mat_roughness", "mat_specular_weight", "mat_emission",
                 "light_color", "light_size", "light_spot", "world_color", "object_xform",
                 "light_xform", "cam_xform", "shutter_curve"):
        arr = getattr(scene, name)
        if not np.all(np.isfinite(arr)):
            bad(name, "must be finite")
    for name in ("mat_diffuse", "mat_specular", "mat_roughness", "mat_emission", "light_color",
                 "light_size", "world_color", "shutter_curve"):
        if np.any(getattr(scene, name) < 0):
            bad(name, "must be non-negative")
    if np.any((scene.mat_specular_weight < 0) | (scene.mat_specular_weight > 1)):
        bad("mat_specular_weight", "must lie in [0, 1]")
    if dims["K"] < 2 or scene.shutter_curve.sum() <= 0:
        bad("shutter_curve", "needs at least 2 points and a positive sum")
    if np.any(scene.resolution < 1):
        bad("resolution", "width and height must be at least 1")
    if float(scene.cam_lens_mm) <= 0:
        bad("cam_lens_mm", "must be positive")
    if np.any(scene.cam_sensor_mm <= 0):
        bad("cam_sensor_mm", "must be positive")
    if int(scene.cam_sensor_fit) not in (FIT_AUTO, FIT_HORIZONTAL, FIT_VERTICAL):
        bad("cam_sensor_fit", "must be 0 (auto), 1 (horizontal) or 2 (vertical)")
    if float(scene.cam_aperture_radius) < 0:
        bad("cam_aperture_radius", "must be non-negative")
    if float(scene.cam_focus_distance) <= 0:
        bad("cam_focus_distance", "must be positive")
    if float(scene.pixel_aspect) <= 0:
        bad("pixel_aspect", "must be positive")


def empty_scene(width: int = 64, height: int = 64, motion_keys: int = 1) -> Scene:
    """A valid scene with no geometry, no lights, a black world and a default 50 mm camera at the
    origin looking down -Z. Builders (tests, the exporter) fill it in with ``replace``."""
    m = motion_keys
    eye = np.broadcast_to(np.eye(4), (m, 4, 4)).copy()
    return Scene(
        positions=np.zeros((m, 0, 3), np.float32),
        tri_vertices=np.zeros((0, 3), np.int32),
        corner_normals=np.zeros((0, 3, 3), np.float32),
        corner_uvs=np.zeros((0, 3, 2), np.float32),
        tri_material=np.zeros(0, np.int32),
        tri_object=np.zeros(0, np.int32),
        object_xform=np.zeros((0, m, 4, 4)),
        object_names=np.zeros(0, "U1"),
        mat_diffuse=np.zeros((0, 3), np.float32),
        mat_diffuse_tex=np.zeros(0, np.int32),
        mat_specular=np.zeros((0, 3), np.float32),
        mat_roughness=np.zeros(0, np.float32),
        mat_specular_weight=np.zeros(0, np.float32),
        mat_emission=np.zeros((0, 3), np.float32),
        mat_names=np.zeros(0, "U1"),
        tex_pixels=np.zeros((0, 3), np.float32),
        tex_offset=np.zeros(0, np.int64),
        tex_shape=np.zeros((0, 2), np.int64),
        light_type=np.zeros(0, np.int32),
        light_xform=np.zeros((0, m, 4, 4)),
        light_color=np.zeros((0, 3), np.float32),
        light_size=np.zeros((0, 2), np.float32),
        light_spot=np.zeros((0, 2), np.float32),
        world_color=np.zeros(3, np.float32),
        world_tex=-1,
        cam_xform=eye,
        cam_lens_mm=50.0,
        cam_sensor_mm=np.array([36.0, 24.0]),
        cam_sensor_fit=FIT_AUTO,
        cam_shift=np.zeros(2),
        cam_aperture_radius=0.0,
        cam_focus_distance=10.0,
        cam_blades=0,
        cam_blade_rotation=0.0,
        cam_aperture_ratio=1.0,
        cam_clip=np.array([0.1, 1000.0]),
        shutter_curve=np.ones(2),
        resolution=np.array([width, height], np.int64),
    )
