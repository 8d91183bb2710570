"""Cycles' perspective thin-lens camera, with sensor fit, shift, pixel aspect and motion keys.

Camera space is Blender's: the camera looks down -Z with +Y up. The image plane is described
in tan units (the point (tx, ty, -1) in camera space). With the fitted sensor size s_mm
(AUTO: sensor width along the wider image side; HORIZONTAL: width along x; VERTICAL: height
along y) and the fitted image side V in pixels (W, or H / pixel_aspect for a vertical fit), one
pixel spans q = s_mm / (lens_mm * V) in x and q / pixel_aspect in y, and the shift moves the
image by shift * V pixels (Blender's ``BKE_camera_params_compute_viewplane``). A lens sample
maps to the disk (concentric map) or to the blade polygon of Cycles' ``regular_polygon_sample``,
x divided by the aperture ratio, scaled by the aperture radius; the ray runs from the lens point
through the pinhole ray's point on the focus plane at depth ``focus_distance``. Rays start at
the near clip (as Cycles: origin advanced by clip_start / cos) and end at the far clip.
"""
from __future__ import annotations

import numpy as np

from .geometry import MotionKeys, apply, dot_rows, scale_rows, transform_rows
from .scene import FIT_AUTO, FIT_HORIZONTAL, FIT_VERTICAL


class Camera:
    """The scene's camera. Attributes: width, height (pixels), aperture_radius (m),
    focus_distance (m, camera-space depth), pixels_per_tan (pixels per unit of tan(angle) along
    x at the image centre), pixel_aspect, clip (near, far) in metres along the view axis."""

    def __init__(self, scene):
        self.width, self.height = (int(v) for v in scene.resolution)
        self.pixel_aspect = float(scene.pixel_aspect)
        self.aperture_radius = float(scene.cam_aperture_radius)
        self.focus_distance = float(scene.cam_focus_distance)
        self.blades = int(scene.cam_blades)
        self.blade_rotation = float(scene.cam_blade_rotation)
        self.aperture_ratio = float(scene.cam_aperture_ratio) if scene.cam_aperture_ratio > 0 else 1.0
        self.clip = (float(scene.cam_clip[0]), float(scene.cam_clip[1]))
        lens = float(scene.cam_lens_mm)
        sw, sh = (float(v) for v in scene.cam_sensor_mm)
        fit = int(scene.cam_sensor_fit)
        ycor = 1.0 / self.pixel_aspect       # Blender's yasp / xasp
        if fit == FIT_AUTO:
            fit = FIT_HORIZONTAL if self.width * self.pixel_aspect >= self.height else FIT_VERTICAL
            sensor = sw
        else:
            sensor = sw if fit == FIT_HORIZONTAL else sh
        viewfac = self.width if fit == FIT_HORIZONTAL else ycor * self.height
        self.fit = fit
        self._q = sensor / (lens * viewfac)               # tan units per pixel along x
        self._qy = self._q * ycor                          # tan units per pixel along y
        self._shift_px = np.asarray(scene.cam_shift, np.float64) * viewfac  # in x-pixel units
        self.pixels_per_tan = 1.0 / self._q
        self.motion = MotionKeys(scene.cam_xform)
        self.moving = not bool(self.motion.static[0])
        # a still camera turned without scale keeps unit directions unit (no renormalisation)
        lin = self.motion.lin0[0]
        self._rotation0 = not self.moving and bool(np.allclose(lin.T @ lin, np.eye(3), rtol=0.0, atol=1e-12))

    # ---- image plane ---------------------------------------------------------------------
    def tan_plane(self, px) -> np.ndarray:
        """(N, 2) tan-space image-plane coordinates (x right, y up) of pixel positions px (N, 2)."""
        px = np.asarray(px, np.float64)
        out = np.empty((px.shape[0], 2), order="F")  # (column by column: contiguous columns)
        np.multiply(px[:, 0] - (0.5 * self.width - self._shift_px[0]), self._q, out=out[:, 0])
        np.multiply(0.5 * self.height - px[:, 1], self._qy, out=out[:, 1])
        out[:, 1] += self._shift_px[1] * self._q
        return out

    def lens_point(self, lens) -> np.ndarray:
        """(N, 2) camera-space lens positions in metres for lens samples (N, 2) in [0, 1)^2."""
        lens = np.asarray(lens, np.float64)
        if self.blades >= 3:
            p = _polygon_sample(self.blades, self.blade_rotation, lens)
        else:
            p = _concentric_disk(lens)
        p[:, 0] /= self.aperture_ratio
        return p * self.aperture_radius

    def rays_camera(self, px, lens):
        """Camera-space rays (org (N, 3), dir (N, 3) unit, cos (N,) of the pinhole ray to the
        view axis), before clipping and motion."""
        tp = self.tan_plane(px)
        d = np.empty((tp.shape[0], 3))
        d[:, :2] = tp
        d[:, 2] = -1.0
        cos = 1.0 / np.sqrt(tp[:, 0] * tp[:, 0] + tp[:, 1] * tp[:, 1] + 1.0)
        org = np.zeros_like(d)
        if self.aperture_radius > 0:
            lp = self.lens_point(lens)
            org[:, :2] = lp
            # focus point d * focus_distance, divided by focus_distance to stay finite at huge values
            d[:, :2] -= lp / self.focus_distance
        return org, scale_rows(d, 1.0 / np.sqrt(dot_rows(d, d)), out=d), cos

    # ---- world rays ----------------------------------------------------------------------
    def rays(self, px, lens, time, with_tmax: bool = False):
        """World-space camera rays: px (N, 2) pixels, lens (N, 2) in [0, 1)^2, time (N,) in [0, 1].
        Returns org (N, 3) float64 (on the near clip plane) and dir (N, 3) float64 unit, and with
        ``with_tmax`` also ``clip_tmax(px)`` (N,)."""
        if self._rotation0:
            return self._rays_still(px, lens, with_tmax)
        if not self.moving:
            return self._rays_fixed(px, lens, with_tmax)
        org, d, cos = self.rays_camera(px, lens)       # a moving camera: per-ray transforms
        org = org + scale_rows(d, self.clip[0] / cos)
        a, b = self.motion.at(np.broadcast_to(np.asarray(time, np.float64), (org.shape[0],)))
        org_w = apply(a, b, org)
        dir_w = np.einsum("nij,nj->ni", a, d)
        scale_rows(dir_w, 1.0 / np.sqrt(dot_rows(dir_w, dir_w)), out=dir_w)
        if with_tmax:
            return org_w, dir_w, (self.clip[1] - self.clip[0]) / cos
        return org_w, dir_w

    def _rays_fixed(self, px, lens, with_tmax):
        """``rays`` of a still camera (any linear part), column by column: the operations of
        ``rays_camera`` then one transform and a renormalisation, in the same order (the same
        rays), on contiguous (N,) columns instead of strided (N, 3) ones."""
        tp = self.tan_plane(px)
        dx, dy = tp[:, 0].copy(), tp[:, 1].copy()
        r2 = dx * dx
        r2 += dy * dy
        r2 += 1.0
        cos = 1.0 / np.sqrt(r2)
        n = tp.shape[0]
        if self.aperture_radius > 0:
            lp = self.lens_point(lens)
            ox, oy = lp[:, 0], lp[:, 1]
            dx -= ox / self.focus_distance
            dy -= oy / self.focus_distance
        else:
            ox = oy = np.zeros(n)
        r2 = dx * dx  # |d|^2 with d = (dx, dy, -1)
        r2 += dy * dy
        r2 += 1.0
        inv = 1.0 / np.sqrt(r2)
        dx *= inv
        dy *= inv
        dz = -inv                                # (-1 * inv)
        step = self.clip[0] / cos                # from the lens point to the near clip plane
        cols = [ox + dx * step, oy + dy * step, 0.0 + dz * step]
        a, b = self.motion.lin0[0], self.motion.trans[0, 0]
        org_w, dir_w = np.empty((n, 3)), np.empty((n, 3))
        w = []
        for i in range(3):  # loop over the world axes (transform_rows' sums)
            o = cols[0] * a[i, 0]
            o += cols[1] * a[i, 1]
            o += cols[2] * a[i, 2]
            o += b[i]
            org_w[:, i] = o
            c = dx * a[i, 0]
            c += dy * a[i, 1]
            c += dz * a[i, 2]
            w.append(c)
        r2 = w[0] * w[0]
        r2 += w[1] * w[1]
        r2 += w[2] * w[2]
        inv = 1.0 / np.sqrt(r2)
        for i in range(3):  # loop over the world axes
            np.multiply(w[i], inv, out=dir_w[:, i])
        if with_tmax:
            return org_w, dir_w, (self.clip[1] - self.clip[0]) / cos
        return org_w, dir_w

    def _rays_still(self, px, lens, with_tmax):
        """``rays`` of a still camera turned without scale, column by column straight into world
        space (the camera-space direction's components folded into the rotation; the same rays
        as ``rays_camera`` then the transform, to float64 rounding)."""
        tp = self.tan_plane(px)
        tx, ty = tp[:, 0], tp[:, 1]
        r2 = tx * tx
        r2 += ty * ty
        r2 += 1.0
        inv_cos = np.sqrt(r2)                    # 1 / cos of the pinhole ray to the view axis
        lensed = self.aperture_radius > 0
        if lensed:
            lp = self.lens_point(lens)
            dx, dy = lp[:, 0] * (-1.0 / self.focus_distance), lp[:, 1] * (-1.0 / self.focus_distance)
            dx += tx
            dy += ty
            r2 = dx * dx
            r2 += dy * dy
            r2 += 1.0
            inv_len = 1.0 / np.sqrt(r2)
        else:
            dx, dy, inv_len = tx, ty, 1.0 / inv_cos
        a, b = self.motion.lin0[0], self.motion.trans[0, 0]
        n = tp.shape[0]
        org_w, dir_w = np.empty((n, 3)), np.empty((n, 3))
        step = inv_cos * self.clip[0]            # from the lens point to the near clip plane
        col, tmp = np.empty(n), np.empty(n)  # (reused: fresh (N,) arrays cost more than the products)
        for i in range(3):  # loop over the world axes (contiguous temporaries, one strided store each)
            np.multiply(dx, a[i, 0], out=col)
            col += np.multiply(dy, a[i, 1], out=tmp)
            col -= a[i, 2]
            col *= inv_len
            dir_w[:, i] = col
            o = np.multiply(col, step, out=col)
            o += b[i]
            if lensed:
                o += np.multiply(lp[:, 0], a[i, 0], out=tmp)
                o += np.multiply(lp[:, 1], a[i, 1], out=tmp)
            org_w[:, i] = o
        if with_tmax:
            return org_w, dir_w, (self.clip[1] - self.clip[0]) * inv_cos
        return org_w, dir_w

    def clip_tmax(self, px) -> np.ndarray:
        """(N,) ray length from ``rays``' origins to the far clip plane (Cycles' cliplength / cos)."""
        tp = np.asarray(self.tan_plane(px))
        cos = 1.0 / np.sqrt(1.0 + (tp[:, 0] * tp[:, 0] + tp[:, 1] * tp[:, 1]))
        return (self.clip[1] - self.clip[0]) / cos

    def to_world(self, time):
        """Interpolated camera-to-world transforms at ``time`` (N,): (A (N, 3, 3), b (N, 3))."""
        return self.motion.at(np.atleast_1d(np.asarray(time, np.float64)))

    def position(self, time) -> np.ndarray:
        """(N, 3) world position of the camera (pinhole / lens centre) at ``time`` (N,)."""
        return self.to_world(time)[1]

    def forward(self, time) -> np.ndarray:
        """(N, 3) unit world view direction (camera -Z) at ``time`` (N,)."""
        a, _ = self.to_world(time)
        f = -a[:, :, 2]
        return f / np.linalg.norm(f, axis=1, keepdims=True)

    def project(self, p, time):
        """Project world points p (N, 3) at shutter times ``time`` (N,) through the pinhole.
        Returns px (N, 2) image coordinates (x right, y down) and depth (N,) camera-space depth
        in metres (along -Z); px is meaningful only where depth > 0 (else it is 0)."""
        p = np.asarray(p, np.float64)
        time = np.broadcast_to(np.asarray(time, np.float64), (p.shape[0],))
        if self.moving:
            ainv, binv = self.motion.inverse_at(time)
            c = apply(ainv, binv, p)
        else:  # one matrix for every point
            ainv = self.motion.inv0[0]
            c = transform_rows(p - self.motion.trans[0, 0], ainv)
        depth = -c[:, 2]
        ok = depth > 0
        inv = np.divide(1.0, depth, out=np.zeros_like(depth), where=ok)
        tx, ty = c[:, 0] * inv, c[:, 1] * inv
        x = tx / self._q + 0.5 * self.width - self._shift_px[0]
        y = 0.5 * self.height - (ty - self._shift_px[1] * self._q) / self._qy
        px = np.where(ok[:, None], np.stack([x, y], axis=1), 0.0)
        return px, depth


def _concentric_disk(u) -> np.ndarray:
    """(N, 2) points on the unit disk, uniform, from (N, 2) in [0, 1)^2 (Shirley-Chiu map; the
    angle's cosine and sine in float32, 10x faster: positions within 3e-7 of the disk's)."""
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    big_a = np.abs(a) > np.abs(b)
    r = np.where(big_a, a, b)                       # the larger coordinate (0 only at the centre,
    centre = r == 0                                 # where the smaller one is 0 too)
    ratio = np.where(big_a, b, a)
    ratio /= np.where(centre, 1.0, r)
    ratio *= np.pi / 4
    phi = np.where(big_a, ratio, (np.pi / 2) - ratio)
    phi[centre] = 0.0
    out = np.empty((u.shape[0], 2), order="F")
    phi = phi.astype(np.float32)
    np.multiply(r, np.cos(phi), out=out[:, 0])
    np.multiply(r, np.sin(phi), out=out[:, 1])
    return out


def _polygon_sample(corners: int, rotation: float, u) -> np.ndarray:
    """(N, 2) uniform points in the regular polygon with ``corners`` vertices on the unit circle,
    as Cycles' regular_polygon_sample (one triangle per corner, rotated by ``rotation``)."""
    x = u[:, 0] * corners
    corner = np.minimum(np.floor(x), corners - 1)
    a = np.sqrt(np.clip(x - corner, 0.0, 1.0))
    b = u[:, 1] * a
    a = 1.0 - a
    half = np.pi / corners
    px = (a + b) * np.cos(half)
    py = (a - b) * np.sin(half)
    rot = rotation + corner * 2.0 * np.pi / corners
    cr, sr = np.cos(rot), np.sin(rot)
    return np.stack([cr * px - sr * py, sr * px + cr * py], axis=1)
