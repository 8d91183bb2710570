"""The active camera: thin lens as Cycles models it (see ../shared notes, cycles-conventions).

Aperture radius (m) = lens_mm * 1e-3 / (2 * f-stop) when depth of field is on, else 0 (pinhole).
Focus distance is camera-space depth: the focus object's position projected on the view axis,
or ``dof.focus_distance``. The camera matrix is orthonormalised (Cycles ignores camera scale).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...core.scene import FIT_AUTO, FIT_HORIZONTAL, FIT_VERTICAL

FITS = {"AUTO": FIT_AUTO, "HORIZONTAL": FIT_HORIZONTAL, "VERTICAL": FIT_VERTICAL}
MIN_FOCUS = 1e-4  # metres: a focus point on or behind the lens is clamped here


@dataclass
class CameraExport:
    xform: np.ndarray   # (4, 4) float64 camera-to-world at the current frame, orthonormal
    fields: dict        # the Scene's cam_* scalar/array fields other than cam_xform


def orthonormal(m) -> np.ndarray:
    """A 4x4 matrix with its upper 3x3 columns normalised (scale removed), float64."""
    m = np.array(m, np.float64)
    lengths = np.linalg.norm(m[:3, :3], axis=0)
    m[:3, :3] /= np.where(lengths > 0, lengths, 1.0)
    return m


def focus_distance(ctx, cam_ob, cam_xform: np.ndarray) -> float:
    """Camera-space depth (m) of the focus plane for ``cam_ob``'s depth-of-field settings."""
    dof = cam_ob.data.dof
    target = dof.focus_object
    if target is None:
        return float(dof.focus_distance)
    target = target.evaluated_get(ctx.depsgraph)
    point = np.array(target.matrix_world.translation, np.float64)
    bone_name = getattr(dof, "focus_subtarget", "")
    if bone_name and target.type == "ARMATURE" and bone_name in target.pose.bones:
        point = np.array(target.matrix_world @ target.pose.bones[bone_name].head, np.float64)
    forward = -cam_xform[:3, 2]
    return float(np.dot(point - cam_xform[:3, 3], forward))


def export_camera(ctx, cam_ob) -> CameraExport:
    """The Scene's camera fields for the scene camera ``cam_ob`` at the current frame."""
    cam_eval = cam_ob.evaluated_get(ctx.depsgraph)
    cam = cam_eval.data
    xform = orthonormal(cam_eval.matrix_world)
    if cam.type != "PERSP":
        ctx.warn(f"camera '{cam_ob.name}': {cam.type.lower()} cameras are not supported, "
                 "rendered as a perspective camera with the same lens")
    aperture = 0.0
    focus = float(cam.dof.focus_distance)
    if cam.dof.use_dof:
        fstop = float(cam.dof.aperture_fstop)
        aperture = cam.lens * 1e-3 / (2.0 * fstop) if fstop > 0 else 0.0
        focus = focus_distance(ctx, cam_ob, xform)
    if focus < MIN_FOCUS:
        if cam.dof.use_dof:
            ctx.warn(f"camera '{cam_ob.name}': focus point at {focus:.4g} m is on or behind the "
                     f"lens, clamped to {MIN_FOCUS} m")
        focus = max(focus, MIN_FOCUS)
    blades = int(cam.dof.aperture_blades)
    return CameraExport(xform=xform, fields=dict(
        cam_lens_mm=float(cam.lens),
        cam_sensor_mm=np.array([cam.sensor_width, cam.sensor_height], np.float64),
        cam_sensor_fit=FITS[cam.sensor_fit],
        cam_shift=np.array([cam.shift_x, cam.shift_y], np.float64),
        cam_aperture_radius=float(aperture),
        cam_focus_distance=float(focus),
        cam_blades=blades if blades >= 3 else 0,
        cam_blade_rotation=float(cam.dof.aperture_rotation),
        cam_aperture_ratio=float(cam.dof.aperture_ratio),
        cam_clip=np.array([cam.clip_start, cam.clip_end], np.float64),
    ))


def camera_xform(ctx, cam_ob) -> np.ndarray:
    """(4, 4) float64 orthonormal camera-to-world of ``cam_ob`` as currently evaluated."""
    return orthonormal(cam_ob.evaluated_get(ctx.depsgraph).matrix_world)
