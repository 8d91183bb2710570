"""Moving occluders in the covariance pass: the occlusion grid keeps each voxel's mean velocity, and
a blocker met on a path segment enters the spectrum in its moving frame (paper section 4.2, motion
of the occluders), so a still receiver under a moving occluder gets time content."""
import numpy as np
import pytest

from core import covariance as cv
from core.build import SceneBuilder, box_mesh, look_at, plane_mesh, translate
from core.covariance_pass import CovarianceTracer
from core.occlusion_grid import OcclusionGrid
from core.settings import RenderSettings
from core.uniform import TraceContext

SPEED = 0.6     # the occluder's travel along +x over the shutter (m)


def _scene(moving: bool):
    """A still floor, a small box 0.5 m above it moving by SPEED along x (or still), a rect light
    above both, a pinhole camera looking down at the shadow."""
    b = SceneBuilder(24, 16, motion_keys=2)
    b.mesh(*plane_mesh(6, 6)[:2], b.material())
    keys = [translate(-0.5 * SPEED, 0, 0.5), translate(0.5 * SPEED, 0, 0.5)] if moving else translate(0, 0, 0.5)
    b.mesh(*box_mesh(0.4, 0.4, 0.05)[:2], b.material(), xform=keys)
    b.rect_light((40, 40, 40), 0.3, 0.3, translate(0, 0, 3))
    b.set_camera(look_at((0, -0.01, 2.5), (0, 0, 0)))
    return b.build()


@pytest.mark.parametrize("moving", [True, False])
def test_grid_voxels_hold_the_occluders_mean_velocity(moving):
    scene = _scene(moving)
    grid = OcclusionGrid.build(scene, 32, np.random.default_rng(0))
    if not moving:
        assert grid.velocity is None
        return
    # voxels at the box's height move at SPEED per shutter along x, the floor's do not move
    k = np.argwhere(grid.index >= 0)
    z = grid.origin[2] + (k[:, 2] + 0.5) * grid.cell
    rows = grid.index[tuple(k.T)]
    box, floor = np.abs(z - 0.5) < grid.cell, np.abs(z) < grid.cell
    assert box.sum() > 3 and floor.sum() > 50
    np.testing.assert_allclose(grid.velocity[rows[box]], [[SPEED, 0.0, 0.0]] * box.sum(), atol=1e-6)
    assert np.all(grid.velocity[rows[floor]] == 0)


def test_travel_past_a_moving_blocker_is_the_moving_frame_blocker_travelled():
    """_travel_occluded with a velocity adds T(b)^T M^T B M T(b): B the blocker (eq. 13) on the
    frame, M the moving frame (cv.from_moving_frame), b the rest of the way."""
    scene = _scene(True)
    ctx = TraceContext(scene, RenderSettings())
    tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 16, np.random.default_rng(0)))
    ctx.accel.close()
    n = np.array([0.3, 0.2, 0.93])
    n /= np.linalg.norm(n)
    N = np.outer(n, n).reshape(9, 1) * 2.0
    ex, ey = np.array([[1.0], [0.0], [0.0]]), np.array([[0.0], [1.0], [0.0]])
    s, length, edge = np.array([0.3]), np.array([2.0]), np.array([0.01])
    v = np.array([[0.7], [-0.4], [0.5]])
    X = np.zeros((5, 5, 1))
    tracer._travel_occluded(X, ex, ey, N, s, np.array([True]), length, edge, v)
    width = min(edge[0], tracer.grid.cell)
    B = cv.add_spatial(np.zeros((5, 5)), cv.occlusion_matrix(N.reshape(3, 3), ex[:, 0], ey[:, 0], width))
    ref = cv.travel(cv.from_moving_frame(B, v[:2, 0], [0.0, 0.0]), (1 - s[0]) * length[0])
    np.testing.assert_allclose(X[..., 0], ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    assert abs(ref[0, 4]) > 0 and ref[4, 4] > 0


@pytest.mark.parametrize("moving", [True, False])
def test_still_floor_in_a_moving_shadow_gets_time_content(moving):
    scene = _scene(moving)
    ctx = TraceContext(scene, RenderSettings())
    tracer = CovarianceTracer(ctx, OcclusionGrid.build(scene, 32, np.random.default_rng(0)))
    rng = np.random.default_rng(3)
    n = 6000
    X, weight, occluded, *_, obj = tracer.paths(rng.random((n, 2)) * [24, 16], rng.random((n, 2)), rng.random(n), rng)
    ctx.accel.close()
    floor = (obj == 0) & np.isfinite(X).all(axis=(0, 1))
    shadowed = floor & (occluded > 0)
    assert shadowed.sum() > 30 and (floor & (occluded == 0)).sum() > 30
    tt = X[4, 4]
    assert np.all(tt[floor & (occluded == 0)] == 0)          # nothing moves along their paths
    if moving:
        assert np.mean(tt[shadowed] > 0) > 0.9
    else:
        assert np.all(tt[shadowed] == 0)
