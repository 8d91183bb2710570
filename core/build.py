"""Build ``Scene`` objects from Python: meshes, primitives, materials, lights, camera.

Used by tests, benchmarks and researchers; the Blender exporter fills ``Scene`` directly. Motion
is given as a list of per-key 4x4 transforms (length M) or one transform for still objects.
"""
from __future__ import annotations

import numpy as np

from .scene import (FIT_AUTO, LIGHT_DISK, LIGHT_POINT, LIGHT_RECT, LIGHT_SPOT, LIGHT_SUN, Scene,
                    empty_scene, validate)


def translate(x: float, y: float, z: float) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = (x, y, z)
    return m


def rotate(axis, angle: float) -> np.ndarray:
    """4x4 rotation by ``angle`` radians about ``axis`` (right-handed)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    m = np.eye(4)
    m[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * (k @ k)
    return m


def scale(sx: float, sy: float | None = None, sz: float | None = None) -> np.ndarray:
    return np.diag([sx, sx if sy is None else sy, sx if sz is None else sz, 1.0])


def look_at(eye, target, up=(0, 0, 1)) -> np.ndarray:
    """Camera-to-world matrix for a camera at ``eye`` looking at ``target`` (-Z forward, +Y up)."""
    eye, target, up = (np.asarray(v, float) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross((0, 1, 0), back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


def plane_mesh(size_x: float = 2.0, size_y: float = 2.0):
    """A plane in z = 0 facing +Z, centred at the origin. Returns (vertices, faces, uvs)."""
    hx, hy = size_x / 2, size_y / 2
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    return v, f, uv


def sphere_mesh(radius: float = 1.0, segments: int = 48, rings: int = 24):
    """A UV sphere centred at the origin. Returns (vertices, faces, uvs) with smooth normals
    recoverable as vertices / radius."""
    th = np.linspace(0, np.pi, rings + 1)
    ph = np.linspace(0, 2 * np.pi, segments + 1)
    T, P = np.meshgrid(th, ph, indexing="ij")
    v = radius * np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    uv = np.stack([P / (2 * np.pi), 1 - T / np.pi], -1).reshape(-1, 2)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a = i * (segments + 1) + j
    b, c, d = a + segments + 1, a + segments + 2, a + 1
    f = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    area = np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    return v, f[area > 1e-12 * radius * radius], uv


def box_mesh(sx: float = 1.0, sy: float = 1.0, sz: float = 1.0):
    """An axis-aligned box centred at the origin with flat faces. Returns (vertices, faces, uvs)."""
    verts, faces, uvs = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            u_ax, v_ax = [a for a in range(3) if a != axis]
            if (sign < 0) != (axis == 1):  # keep cross(u, v) along the outward normal
                u_ax, v_ax = v_ax, u_ax
            base = len(verts)
            for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                p = np.zeros(3)
                p[axis], p[u_ax], p[v_ax] = sign, du, dv
                verts.append(p * 0.5 * np.array([sx, sy, sz]))
                uvs.append(((du + 1) / 2, (dv + 1) / 2))
            faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
    return np.array(verts), np.array(faces), np.array(uvs, float)


def material_fields(rows, names) -> dict:
    """The Scene's mat_* fields from material ``rows`` (dicts with keys diffuse, specular (RGB),
    roughness, weight (specular weight), emission (RGB), tex (diffuse texture index or -1)) and
    their ``names``; used by SceneBuilder and the Blender exporter."""
    return dict(
        mat_diffuse=np.array([r["diffuse"] for r in rows], np.float32).reshape(-1, 3),
        mat_diffuse_tex=np.array([r["tex"] for r in rows], np.int32),
        mat_specular=np.array([r["specular"] for r in rows], np.float32).reshape(-1, 3),
        mat_roughness=np.array([r["roughness"] for r in rows], np.float32),
        mat_specular_weight=np.array([r["weight"] for r in rows], np.float32),
        mat_emission=np.array([r["emission"] for r in rows], np.float32).reshape(-1, 3),
        mat_names=np.array(list(names), dtype=str))


class SceneBuilder:
    """Accumulates objects, materials, textures and lights, then ``build()``s a validated Scene.

    ``motion_keys`` M fixes how many shutter keys every transform list has (1 = still).
    """

    def __init__(self, width: int = 64, height: int = 64, motion_keys: int = 1):
        self.m = motion_keys
        self.base = empty_scene(width, height, motion_keys)
        self.objects, self.materials, self.textures, self.lights = [], [], [], []
        self.camera = {}
        self.world = {"world_color": np.zeros(3, np.float32), "world_tex": -1}

    def _keys(self, xform) -> np.ndarray:
        x = np.asarray(np.eye(4) if xform is None else xform, float)
        x = np.broadcast_to(x, (self.m, 4, 4)) if x.ndim == 2 else x
        if x.shape != (self.m, 4, 4):
            raise ValueError(f"expected one 4x4 transform or {self.m} of them, got shape {x.shape}")
        return x.copy()

    def texture(self, pixels) -> int:
        """Add an (H, W, 3) linear RGB image, row 0 = top; returns its index."""
        self.textures.append(np.asarray(pixels, np.float32)[..., :3])
        return len(self.textures) - 1

    def material(self, diffuse=(0.8, 0.8, 0.8), specular=(1, 1, 1), roughness=0.5,
                 specular_weight=0.0, emission=(0, 0, 0), diffuse_tex=-1, name=None) -> int:
        """Add a material (see ``Scene``); returns its index."""
        self.materials.append(dict(diffuse=diffuse, specular=specular, roughness=roughness,
                                   weight=specular_weight, emission=emission, tex=diffuse_tex,
                                   name=name or f"material{len(self.materials)}"))
        return len(self.materials) - 1

    def mesh(self, vertices, faces, material: int, xform=None, uvs=None, normals=None,
             vertex_keys=None, name=None) -> int:
        """Add a triangle mesh. ``vertices`` (V, 3) object space; ``faces`` (T, 3); ``uvs`` and
        ``normals`` per vertex (smooth) or None (flat normals, zero UVs); ``vertex_keys`` (M, V, 3)
        for a deforming mesh. Returns the object index."""
        v = np.asarray(vertices, float)
        f = np.asarray(faces, np.int64)
        keys = np.broadcast_to(v, (self.m,) + v.shape) if vertex_keys is None else np.asarray(vertex_keys, float)
        if normals is None:
            n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
            corner_n = np.repeat(n[:, None], 3, axis=1)
        else:
            nn = np.asarray(normals, float)
            corner_n = nn[f] / np.maximum(np.linalg.norm(nn[f], axis=-1, keepdims=True), 1e-30)
        corner_uv = np.zeros((len(f), 3, 2)) if uvs is None else np.asarray(uvs, float)[f]
        self.objects.append(dict(keys=keys, faces=f, n=corner_n, uv=corner_uv, material=material,
                                 xform=self._keys(xform), name=name or f"object{len(self.objects)}"))
        return len(self.objects) - 1

    def light(self, kind: int, color, xform=None, size=(0.0, 0.0), spot=(0.0, 0.0)) -> int:
        """Add a light of ``kind`` (LIGHT_*), in the units ``Scene`` documents."""
        self.lights.append(dict(kind=kind, color=color, xform=self._keys(xform), size=size, spot=spot))
        return len(self.lights) - 1

    def rect_light(self, radiance, size_x, size_y, xform=None):
        return self.light(LIGHT_RECT, radiance, xform, (size_x, size_y))

    def disk_light(self, radiance, diameter, xform=None):
        return self.light(LIGHT_DISK, radiance, xform, (diameter, diameter))

    def point_light(self, intensity, position, radius=0.0):
        return self.light(LIGHT_POINT, intensity, translate(*position), (radius, 0.0))

    def spot_light(self, intensity, xform, half_angle, blend=0.0, radius=0.0):
        return self.light(LIGHT_SPOT, intensity, xform, (radius, 0.0), (half_angle, blend))

    def sun_light(self, irradiance, xform, angle=0.0):
        return self.light(LIGHT_SUN, irradiance, xform, (angle, 0.0))

    def set_world(self, color, texture: int = -1):
        self.world = {"world_color": np.asarray(color, np.float32), "world_tex": int(texture)}

    def set_camera(self, xform, lens_mm=50.0, sensor_mm=(36.0, 24.0), fit=FIT_AUTO, fstop=None,
                   aperture_radius=0.0, focus_distance=10.0, blades=0, blade_rotation=0.0,
                   aperture_ratio=1.0, shift=(0.0, 0.0), clip=(0.01, 1e4)):
        """Thin-lens camera; ``fstop`` (if given) sets the aperture radius as Cycles does:
        lens_mm * 1e-3 / (2 * fstop) metres."""
        if fstop is not None:
            aperture_radius = lens_mm * 1e-3 / (2.0 * fstop)
        self.camera = dict(cam_xform=self._keys(xform), cam_lens_mm=float(lens_mm),
                           cam_sensor_mm=np.asarray(sensor_mm, float), cam_sensor_fit=int(fit),
                           cam_aperture_radius=float(aperture_radius),
                           cam_focus_distance=float(focus_distance), cam_blades=int(blades),
                           cam_blade_rotation=float(blade_rotation),
                           cam_aperture_ratio=float(aperture_ratio),
                           cam_shift=np.asarray(shift, float), cam_clip=np.asarray(clip, float))

    def build(self, shutter_curve=(1.0, 1.0)) -> Scene:
        objs, mats, lights, texs = self.objects, self.materials, self.lights, self.textures
        vstart = np.cumsum([0] + [o["keys"].shape[1] for o in objs])
        fields = dict(
            positions=np.concatenate([o["keys"] for o in objs], axis=1).astype(np.float32)
            if objs else self.base.positions,
            tri_vertices=np.concatenate([o["faces"] + s for o, s in zip(objs, vstart)]).astype(np.int32)
            if objs else self.base.tri_vertices,
            corner_normals=np.concatenate([o["n"] for o in objs]).astype(np.float32) if objs else self.base.corner_normals,
            corner_uvs=np.concatenate([o["uv"] for o in objs]).astype(np.float32) if objs else self.base.corner_uvs,
            tri_material=np.concatenate([np.full(len(o["faces"]), o["material"]) for o in objs]).astype(np.int32)
            if objs else self.base.tri_material,
            tri_object=np.concatenate([np.full(len(o["faces"]), i) for i, o in enumerate(objs)]).astype(np.int32)
            if objs else self.base.tri_object,
            object_xform=np.array([o["xform"] for o in objs]).reshape(len(objs), self.m, 4, 4),
            object_names=np.array([o["name"] for o in objs], dtype="U64"),
            **material_fields(mats, [m["name"] for m in mats]),
            tex_pixels=np.concatenate([t.reshape(-1, 3) for t in texs]) if texs else self.base.tex_pixels,
            tex_offset=np.cumsum([0] + [t.shape[0] * t.shape[1] for t in texs])[:-1].astype(np.int64),
            tex_shape=np.array([t.shape[:2] for t in texs], np.int64).reshape(-1, 2),
            light_type=np.array([l["kind"] for l in lights], np.int32),
            light_xform=np.array([l["xform"] for l in lights]).reshape(len(lights), self.m, 4, 4),
            light_color=np.array([l["color"] for l in lights], np.float32).reshape(-1, 3),
            light_size=np.array([l["size"] for l in lights], np.float32).reshape(-1, 2),
            light_spot=np.array([l["spot"] for l in lights], np.float32).reshape(-1, 2),
            shutter_curve=np.asarray(shutter_curve, np.float64),
            **self.world, **self.camera,
        )
        scene = self.base.replace(**fields)
        validate(scene)
        return scene


__all__ = ["SceneBuilder", "translate", "rotate", "scale", "look_at", "plane_mesh", "sphere_mesh",
           "box_mesh", "LIGHT_RECT", "LIGHT_DISK", "LIGHT_POINT", "LIGHT_SPOT", "LIGHT_SUN"]
