"""BSDF tests: energy (white furnace), reciprocity, pdf normalisation, sampling consistent with eval."""
from types import SimpleNamespace

import numpy as np
import pytest

from core import materials
from core.build import SceneBuilder


def _scene(**mat):
    b = SceneBuilder(4, 4)
    b.material(**mat)
    return b.build()


def _surf(n, normal=(0.0, 0.0, 1.0), uv=(0.25, 0.25)):
    nrm = np.tile(np.asarray(normal, float) / np.linalg.norm(normal), (n, 1))
    return SimpleNamespace(ns=nrm, ng=nrm.copy(), uv=np.tile(uv, (n, 1)), material=np.zeros(n, int))


def _dir(theta, phi=0.3):
    return np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])


def _sphere_grid(k=400):
    """Midpoint quadrature over the sphere in (cos theta, phi): directions (k*2k, 3), weight."""
    z = (np.arange(k) + 0.5) / k * 2 - 1
    ph = (np.arange(2 * k) + 0.5) / (2 * k) * 2 * np.pi
    Z, P = np.meshgrid(z, ph, indexing="ij")
    r = np.sqrt(1 - Z ** 2)
    d = np.stack([r * np.cos(P), r * np.sin(P), Z], -1).reshape(-1, 3)
    return d, 4 * np.pi / d.shape[0]


MATS = {
    "lambert": dict(diffuse=(0.7, 0.5, 0.3)),
    "ggx_0.4": dict(specular=(0.9, 0.8, 0.7), roughness=0.4, specular_weight=1.0),
    "ggx_0.7": dict(specular=(1, 1, 1), roughness=0.7, specular_weight=1.0),
    "mix": dict(diffuse=(0.6, 0.6, 0.6), specular=(1, 1, 1), roughness=0.5, specular_weight=0.4),
}


@pytest.mark.parametrize("name", MATS)
def test_pdf_integrates_to_the_probability_of_a_valid_sample(name):
    """The pdf's integral over the sphere equals the fraction of samples that are not rejected
    (GGX reflects some microfacet samples below the horizon): 1 for Lambert."""
    scene = _scene(**MATS[name])
    d, w = _sphere_grid()
    rng = np.random.default_rng(0)
    n = 200000
    for theta in (0.0, 0.5, 1.2):
        wo = np.tile(_dir(theta), (len(d), 1))
        _, pdf = materials.eval(scene, _surf(len(d)), wo, d)
        _, _, pdf_s, _ = materials.sample(scene, _surf(n), wo[:n], rng.random((n, 2)), rng.random(n))
        total = pdf.sum() * w
        assert abs(total - (pdf_s > 0).mean()) < 0.006, (theta, total, (pdf_s > 0).mean())
        if name == "lambert":
            assert abs(total - 1) < 1e-3


@pytest.mark.parametrize("name", MATS)
def test_sampled_weight_equals_eval_over_pdf(name):
    scene = _scene(**MATS[name])
    rng = np.random.default_rng(1)
    n = 20000
    wo = np.tile(_dir(0.8), (n, 1))
    surf = _surf(n)
    wi, weight, pdf, delta = materials.sample(scene, surf, wo, rng.random((n, 2)), rng.random(n))
    assert not delta.any()
    f, pdf2 = materials.eval(scene, surf, wo, wi)
    ok = pdf > 0
    assert ok.mean() > 0.75
    np.testing.assert_allclose(pdf[ok], pdf2[ok], rtol=1e-8)
    np.testing.assert_allclose(weight[ok], f[ok] / pdf[ok, None], rtol=1e-8)
    assert np.all(weight[~ok] == 0)


@pytest.mark.parametrize("name", MATS)
def test_sampling_distribution_matches_eval(name):
    """E[g(wi) * weight] equals the quadrature of g * f cos: the sampler draws from its pdf."""
    scene = _scene(**MATS[name])
    rng = np.random.default_rng(2)
    n = 400000
    wo1 = _dir(0.6)
    wi, weight, _, _ = materials.sample(scene, _surf(n), np.tile(wo1, (n, 1)), rng.random((n, 2)), rng.random(n))
    d, w = _sphere_grid()
    f, _ = materials.eval(scene, _surf(len(d)), np.tile(wo1, (len(d), 1)), d)
    for g in (lambda x: np.ones(len(x)), lambda x: x[:, 0] + 1, lambda x: x[:, 2] ** 4):
        mc = (g(wi)[:, None] * weight).mean(0)
        quad = (g(d)[:, None] * f).sum(0) * w
        np.testing.assert_allclose(mc, quad, rtol=0.02)


def test_white_furnace_lambert_is_exactly_one():
    scene = _scene(diffuse=(1, 1, 1))
    rng = np.random.default_rng(3)
    n = 1000
    for theta in (0.0, 0.7, 1.4):
        wo = np.tile(_dir(theta), (n, 1))
        _, weight, _, _ = materials.sample(scene, _surf(n), wo, rng.random((n, 2)), rng.random(n))
        np.testing.assert_allclose(weight, 1.0, rtol=1e-12)
    d, w = _sphere_grid()
    f, _ = materials.eval(scene, _surf(len(d)), np.tile(_dir(0.4), (len(d), 1)), d)
    np.testing.assert_allclose(f.sum(0) * w, 1.0, rtol=2e-3)


def test_ggx_loses_energy_only_at_high_roughness_and_never_gains():
    d, w = _sphere_grid()
    for rough, lo in ((0.2, 0.95), (0.6, 0.75), (1.0, 0.25)):
        scene = _scene(specular=(1, 1, 1), roughness=rough, specular_weight=1.0)
        f, _ = materials.eval(scene, _surf(len(d)), np.tile(_dir(0.3), (len(d), 1)), d)
        albedo = f[:, 0].sum() * w
        assert lo < albedo <= 1.0 + 2e-3, (rough, albedo)


@pytest.mark.parametrize("name", MATS)
def test_reciprocity(name):
    scene = _scene(**MATS[name])
    rng = np.random.default_rng(4)
    n = 500
    a = rng.normal(size=(n, 3))
    b = rng.normal(size=(n, 3))
    a[:, 2] = np.abs(a[:, 2])
    b[:, 2] = np.abs(b[:, 2])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    fab, _ = materials.eval(scene, _surf(n), a, b)
    fba, _ = materials.eval(scene, _surf(n), b, a)
    np.testing.assert_allclose(fab / b[:, 2:3], fba / a[:, 2:3], rtol=1e-9)


def test_below_the_surface_is_black():
    scene = _scene(**MATS["mix"])
    wo = np.tile(_dir(0.3), (3, 1))
    wi = np.array([_dir(2.0), _dir(np.pi / 2 + 1e-3), -_dir(0.1)])
    f, pdf = materials.eval(scene, _surf(3), wo, wi)
    assert np.all(f == 0) and np.all(pdf == 0)
    surf = _surf(3)  # shading normal above, geometric normal tilted: light leaks are cut
    surf.ng = np.tile(_dir(1.2, np.pi), (3, 1))
    f, _ = materials.eval(scene, surf, wo, np.tile(_dir(1.0, 0.0), (3, 1)))
    assert np.all(f == 0)


def test_mirror_is_a_delta_lobe_with_the_specular_colour():
    scene = _scene(diffuse=(0.5, 0.5, 0.5), specular=(0.9, 0.6, 0.3), roughness=0.0, specular_weight=0.5)
    n = 4000
    rng = np.random.default_rng(5)
    wo1 = _dir(0.7, 1.0)
    wo = np.tile(wo1, (n, 1))
    wi, weight, pdf, delta = materials.sample(scene, _surf(n), wo, rng.random((n, 2)), rng.random(n))
    assert 0.3 < delta.mean() < 0.9
    np.testing.assert_allclose(wi[delta], np.tile(wo1 * [-1, -1, 1], (delta.sum(), 1)), atol=1e-12)
    assert np.all(pdf[delta] == 0)
    # one-sample lobe selection: the expected weight of the delta lobe is w * specular
    np.testing.assert_allclose((weight * delta[:, None]).mean(0), 0.5 * np.array([0.9, 0.6, 0.3]), rtol=0.05)
    # eval never sees the delta lobe: only the diffuse half remains
    f, _ = materials.eval(scene, _surf(1), wo[:1], wi[delta][:1])
    np.testing.assert_allclose(f[0], 0.5 * 0.5 * wi[delta][0, 2] / np.pi, rtol=1e-9)


def test_textured_albedo_multiplies_the_diffuse_colour():
    b = SceneBuilder(4, 4)
    tex = b.texture(np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 1, 1]]], float))
    b.material(diffuse=(0.5, 0.5, 0.5), diffuse_tex=tex)
    scene = b.build()
    surf = _surf(2, uv=(0.25, 0.75))  # texel centre of row 0 (top), column 0 = red
    surf.uv[1] = (0.75, 0.25)  # bottom right = white
    np.testing.assert_allclose(materials.albedo(scene, surf), [[0.5, 0, 0], [0.5, 0.5, 0.5]], atol=1e-7)


def test_viewer_below_the_shading_normal_keeps_lambert_only():
    scene = _scene(**MATS["mix"])
    surf = _surf(1)
    surf.ng = np.array([_dir(0.4, np.pi)])  # geometric normal tilted away from the shading normal
    wo = np.array([_dir(1.75, 0.0)])        # above ng, below ns (smooth-shading silhouette)
    wi = np.array([_dir(0.3, np.pi)])
    f, pdf = materials.eval(scene, surf, wo, wi)
    np.testing.assert_allclose(f[0], 0.6 * 0.6 * wi[0, 2] / np.pi, rtol=1e-6)  # (1 - w) * diffuse
    assert 0 < pdf[0] < np.inf
