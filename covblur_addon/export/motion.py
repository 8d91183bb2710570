"""Motion blur: evaluate the scene at M sub-frames across the shutter and collect per-key
transforms (objects, lights, camera) and vertex positions of deforming meshes.

Key k of M sits at frame time f + o + S * k / (M - 1) (Cycles' convention), with S =
``render.motion_blur_shutter`` frames and o = 0 (START), -S/2 (CENTER) or -S (END) from
``render.motion_blur_position``. M = (2 << (motion_steps - 1)) + 1 for the largest Cycles
``motion_steps`` among the camera and the objects that have motion blur (3 by default). The shutter
curve is tabulated at ``CURVE_POINTS`` uniform points. The frame is restored exactly afterwards.
When nothing moves, the export collapses to one key (``Tracks.is_static``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import camera_xform, orthonormal
from .mesh import MESH_TYPES, cycles_flag, geometry_key, instance_key, read_positions

CURVE_POINTS = 33
MAX_STEPS = 7  # Cycles' upper limit of motion_steps: 129 keys


@dataclass
class MotionPlan:
    keys: int               # M
    frames: np.ndarray      # (M,) float64 frame times of the keys
    curve: np.ndarray       # (K,) float64 shutter weight over [0, 1]


@dataclass
class Tracks:
    object_xform: np.ndarray   # (O, M, 4, 4) float64
    positions: np.ndarray      # (M, V, 3) float32 object space
    light_xform: np.ndarray    # (L, M, 4, 4) float64
    cam_xform: np.ndarray      # (M, 4, 4) float64

    def is_static(self) -> bool:
        return bool(np.all(self.object_xform == self.object_xform[:, :1])
                    and np.all(self.positions == self.positions[:1])
                    and np.all(self.light_xform == self.light_xform[:, :1])
                    and np.all(self.cam_xform == self.cam_xform[:1]))

    def first_key(self) -> "Tracks":
        return Tracks(self.object_xform[:, :1], self.positions[:1], self.light_xform[:, :1],
                      self.cam_xform[:1])


def shutter_offset(render) -> float:
    """Offset (frames) of the shutter opening from the current frame."""
    s = float(render.motion_blur_shutter)
    return {"START": 0.0, "CENTER": -0.5 * s, "END": -s}[render.motion_blur_position]


def shutter_curve(render) -> np.ndarray:
    """(CURVE_POINTS,) float64 weights of ``render.motion_blur_shutter_curve`` over [0, 1], read
    from its control points with linear interpolation and flat extension (exact for the default
    box and for vector handles; smooth auto handles are approximated: ``CurveMapping.initialize``,
    needed for ``evaluate``, would modify the .blend). Clamped at 0; an all-zero curve gives a box."""
    points = sorted((float(p.location[0]), float(p.location[1]))
                    for p in render.motion_blur_shutter_curve.curves[0].points)
    t = np.linspace(0.0, 1.0, CURVE_POINTS)
    xs = np.array([p[0] for p in points])
    ys = np.array([p[1] for p in points])
    values = np.clip(np.interp(t, xs, ys), 0.0, None) if len(points) else np.ones(CURVE_POINTS)
    return values if values.sum() > 0 else np.ones(CURVE_POINTS)


def motion_keys(scene) -> int:
    """M for ``scene``: 1 without motion blur, else from the largest Cycles motion_steps."""
    if not scene.render.use_motion_blur or scene.render.motion_blur_shutter <= 0:
        return 1
    steps = [int(cycles_flag(scene.camera, "motion_steps", 1))] if scene.camera else []
    steps += [int(cycles_flag(ob, "motion_steps", 1)) for ob in scene.objects
              if ob.type in MESH_TYPES | {"LIGHT"} and cycles_flag(ob, "use_motion_blur", True)]
    s = int(np.clip(max(steps or [1]), 1, MAX_STEPS))
    return (2 << (s - 1)) + 1


def plan(scene) -> MotionPlan:
    """The motion keys of ``scene`` at its current frame and sub-frame."""
    m = motion_keys(scene)
    now = scene.frame_current + scene.frame_subframe
    if m == 1:
        return MotionPlan(1, np.array([now], np.float64), np.ones(2))
    s = float(scene.render.motion_blur_shutter)
    frames = now + shutter_offset(scene.render) + s * np.arange(m) / (m - 1)
    return MotionPlan(m, frames, shutter_curve(scene.render))


class FrameStepper:
    """Sets (frame, sub-frame) through the render engine when there is one, else the scene; and
    puts the original frame back."""

    def __init__(self, scene, engine=None):
        self.scene = scene.original if hasattr(scene, "original") else scene
        self.engine = engine
        self.frame = int(self.scene.frame_current)
        self.subframe = float(self.scene.frame_subframe)

    def set(self, frame_time: float) -> None:
        whole = int(np.floor(frame_time))
        sub = float(frame_time - whole)
        if self.engine is not None:
            self.engine.frame_set(whole, subframe=sub)
        else:
            self.scene.frame_set(whole, subframe=sub)

    def restore(self) -> None:
        if self.engine is not None:
            self.engine.frame_set(self.frame, subframe=self.subframe)
        else:
            self.scene.frame_set(self.frame, subframe=self.subframe)


def sample_keys(ctx, motion_plan: MotionPlan, engine, geo, light_rows) -> Tracks:
    """Evaluate the scene at every key of ``motion_plan``; returns per-key ``Tracks`` initialised
    from the current-frame export (``geo``, ``light_rows``) where something is not found."""
    m = motion_plan.keys
    object_xform = np.repeat(geo.xform[:, None], m, axis=1)
    positions = np.repeat(geo.positions[None], m, axis=0)
    light_xform = np.repeat(light_rows.xform[:, None], m, axis=1)
    cam_ob = ctx.scene.camera
    cam_moves = bool(cycles_flag(cam_ob, "use_motion_blur", True))
    cam_xform = np.repeat(camera_xform(ctx, cam_ob)[None], m, axis=0)
    obj_slot = {r.key: i for i, r in enumerate(geo.records) if r.moves}
    deform = {r.key: i for i, r in enumerate(geo.records) if r.moves and r.deforms}
    light_slot = {k: i for i, (k, mv) in enumerate(zip(light_rows.keys, light_rows.moves)) if mv}
    stepper = FrameStepper(ctx.scene, engine)
    try:
        for k, frame_time in enumerate(motion_plan.frames):
            stepper.set(float(frame_time))
            read: dict = {}     # geometry_key -> positions at this key (instances share them)
            for inst in ctx.depsgraph.object_instances:
                ob = inst.object
                if ob.type == "LIGHT":
                    key = instance_key(inst)
                    if key in light_slot:
                        light_xform[light_slot[key], k] = orthonormal(inst.matrix_world)
                    continue
                if ob.type not in MESH_TYPES:
                    continue
                key = instance_key(inst)
                if key in obj_slot:
                    object_xform[obj_slot[key], k] = np.array(inst.matrix_world, np.float64)
                if key in deform:
                    gkey = geometry_key(ob)
                    if gkey not in read:
                        read[gkey] = read_positions(ob)
                    co, rec = read[gkey], geo.records[deform[key]]
                    if co is not None and len(co) == rec.count:   # topology kept: deformation
                        positions[k, rec.start:rec.start + rec.count] = co
            if cam_moves:
                cam_xform[k] = camera_xform(ctx, cam_ob)
    finally:
        stepper.restore()
    return Tracks(object_xform, positions, light_xform, cam_xform)
