import numpy as np
import pytest

from core.build import SceneBuilder, look_at, plane_mesh, rotate, translate
from core.scene import LIGHT_RECT, Scene, SceneError, empty_scene


def _scene(motion_keys=1):
    b = SceneBuilder(32, 24, motion_keys)
    m = b.material(diffuse=(0.5, 0.2, 0.1))
    v, f, uv = plane_mesh(4, 4)
    xf = [translate(0.1 * k, 0, 0) for k in range(motion_keys)]
    b.mesh(v, f, m, xform=xf, uvs=uv)
    b.rect_light((5, 5, 5), 1, 1, translate(0, 0, 3))
    b.set_camera(look_at((0, -5, 2), (0, 0, 0)), fstop=2.8, focus_distance=5)
    return b.build()


def test_save_load_round_trip(tmp_path):
    scene = _scene(3)
    scene.save(tmp_path / "s.npz")
    back = Scene.load(tmp_path / "s.npz")
    for name in ("positions", "tri_vertices", "object_xform", "mat_names", "light_type", "cam_xform"):
        np.testing.assert_array_equal(getattr(back, name), getattr(scene, name))
    assert back.cam_aperture_radius == pytest.approx(50e-3 / (2 * 2.8))
    assert back.light_type[0] == LIGHT_RECT


def test_active_dims_follow_lens_and_motion():
    assert _scene(1).active_dims().tolist() == [True, True, True, True, False]
    moving = _scene(3)
    assert moving.has_motion and moving.active_dims()[4]
    pinhole = moving.replace(cam_aperture_radius=0.0)
    assert pinhole.active_dims().tolist() == [True, True, False, False, True]
    still_keys = _scene(1)
    three_still = SceneBuilder(8, 8, 3).build()
    assert not three_still.has_motion and not still_keys.has_motion


def test_load_names_the_bad_field(tmp_path):
    scene = _scene()
    data = {f: np.asarray(getattr(scene, f)) for f in scene.__dataclass_fields__ if f != "warnings"}
    data["tri_material"] = np.array([0, 7], np.int32)
    np.savez(tmp_path / "bad.npz", version=np.int64(1), **data)
    with pytest.raises(SceneError, match="tri_material"):
        Scene.load(tmp_path / "bad.npz")
    data["tri_material"] = np.zeros(2, np.int32)
    data["corner_uvs"] = data["corner_uvs"][:1]
    np.savez(tmp_path / "bad2.npz", version=np.int64(1), **data)
    with pytest.raises(SceneError, match="corner_uvs"):
        Scene.load(tmp_path / "bad2.npz")


def test_load_rejects_files_that_are_not_scenes(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SceneError, match="not a covblur scene"):
        Scene.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(SceneError, match="version"):
        Scene.load(tmp_path / "other.npz")


def test_empty_scene_is_valid_and_nan_colours_are_not():
    scene = empty_scene()
    from core.scene import validate
    validate(scene)
    with pytest.raises(SceneError, match="world_color"):
        from core.scene import validate
        validate(scene.replace(world_color=np.array([np.nan, 0, 0], np.float32)))


def test_rotation_helper_is_orthonormal():
    r = rotate((1, 2, 3), 0.7)[:3, :3]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)


def test_box_faces_wind_outwards():
    from core.build import box_mesh
    v, f, _ = box_mesh(1, 2, 3)
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centre = v[f].mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", n, centre) > 0)
