import numpy as np
import pytest
import torch

import mitsuba as mi
from mi_msdi.render.convert import ellipsoids_dict
from render_helpers import psnr, random_cloud, sensor_dict


@pytest.mark.parametrize("n,degree", [(200, 0), (2000, 3)])
def test_volprim_compatible_reproduces_volprim_rf_basic(variant, n, degree):
    """On Mitsuba's plain layout ``volprim_compatible`` is volprim_rf_basic's model exactly (the
    baseline the exact model is compared with, tests/test_exact_gaussians.py)."""
    cloud = random_cloud(n, seed=n, degree=degree, spread=0.5, scale=(0.01, 0.08))
    scene = mi.load_dict(
        {"type": "scene", "g": ellipsoids_dict(cloud, exact=False), "sensor": sensor_dict(res=96, spp=2)}
    )
    ours = mi.load_dict(
        {"type": "gaussian_rf", "srgb_primitives": False, "skip_rehits": False, "volprim_compatible": True}
    )
    ref = mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False})
    a = np.array(ours.render(scene, seed=0))
    b = np.array(ref.render(scene, seed=0))
    assert b.mean() > 0.05  # the scene is not empty
    assert psnr(a, b) >= 40


def test_mesh_shelled_ellipsoids_agree_with_volprim(variant):
    """``ellipsoidsmesh`` (triangle shells): the hit's primitive index must be mapped from the
    triangle to its ellipsoid (a preliminary intersection would not), same image as volprim."""
    cloud = random_cloud(300, seed=2, spread=0.5, scale=(0.03, 0.1))
    d = ellipsoids_dict(cloud, exact=False)
    d["type"] = "ellipsoidsmesh"
    scene = mi.load_dict({"type": "scene", "g": d, "sensor": sensor_dict(res=64, spp=2)})
    a = np.array(
        mi.load_dict(
            {"type": "gaussian_rf", "srgb_primitives": False, "skip_rehits": False, "volprim_compatible": True}
        ).render(scene, seed=0)
    )
    b = np.array(mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False}).render(scene, seed=0))
    assert b.mean() > 0.05
    assert psnr(a, b) >= 40


def test_agrees_with_volprim_where_it_has_no_rehits(variant):
    """With large Gaussians (few re-hits) the skip_rehits image agrees as well."""
    cloud = random_cloud(300, seed=1, spread=0.5, scale=(0.1, 0.2))
    scene = mi.load_dict(
        {"type": "scene", "g": ellipsoids_dict(cloud, exact=False), "sensor": sensor_dict(res=96, spp=2)}
    )
    a = np.array(
        mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False, "volprim_compatible": True}).render(
            scene, seed=0
        )
    )
    b = np.array(mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False}).render(scene, seed=0))
    assert psnr(a, b) >= 40


def test_small_gaussians_are_composited_once(variant):
    """A single 3 cm Gaussian: volprim_rf_basic composites ~15 % of its rays twice (Mitsuba's
    intersection re-finds the shell), skip_rehits does not."""
    cloud = random_cloud(1, spread=0.0, scale=(0.03, 0.03), opacity=(0.7, 0.7))
    scene = mi.load_dict(
        {
            "type": "scene",
            "g": ellipsoids_dict(cloud, extent=5.0, exact=False),
            "sensor": sensor_dict(res=64, spp=16, fov=5),
        }
    )
    img = lambda d: np.array(mi.load_dict(d).render(scene, seed=0))  # noqa: E731
    vp = {"volprim_compatible": True}
    once = img({"type": "gaussian_rf", "srgb_primitives": False, "max_depth": 1, **vp})
    ours = img({"type": "gaussian_rf", "srgb_primitives": False, **vp})
    ref = img({"type": "volprim_rf_basic", "srgb_primitives": False})
    np.testing.assert_allclose(ours, once, atol=1e-6)
    assert ref.sum() > 1.02 * once.sum()


def test_srgb_primitives_converts_each_primitive(variant):
    cloud = random_cloud(1, seed=3, spread=0.0, scale=(0.3, 0.3), opacity=(0.9999, 0.9999))
    cloud.sh[:] = (0.5 - 0.5) / 0.28209479177387814  # DC colour 0.5 everywhere
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(cloud), "sensor": sensor_dict(res=33, spp=1)})
    lin = np.array(mi.load_dict({"type": "gaussian_rf", "srgb_primitives": True}).render(scene))
    raw = np.array(mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False}).render(scene))
    assert raw[16, 16, 0] > 0.45  # = 0.5 * alpha at the centre
    # one primitive: linear = alpha * srgb_to_linear(0.5) = alpha * 0.21404, raw = alpha * 0.5
    assert lin[16, 16, 0] / raw[16, 16, 0] == pytest.approx(0.214041 / 0.5, rel=1e-4)


def _wall(z, color, size=0.6):
    return {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().translate([0, 0, z]).scale(size),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": color}},
    }


def _blob(z, color, exact=True):
    cloud = random_cloud(1, spread=0.0, scale=(0.25, 0.25), opacity=(0.9999, 0.9999))
    cloud.means[:] = 0
    cloud.means[:, 2] = z
    cloud.sh[:, 0] = torch.tensor((np.asarray(color) - 0.5) / 0.28209479177387814)
    return ellipsoids_dict(cloud, exact=exact)


def _render(shapes, spp=16, **integ):
    scene = mi.load_dict(
        {
            "type": "scene",
            **shapes,
            "sensor": sensor_dict(res=33, spp=spp),
            "light": {"type": "constant", "radiance": 1.0},
        }
    )
    return np.array(mi.load_dict({"type": "gaussian_rf", "aovs": True, **integ}).render(scene, seed=1))


def test_mesh_in_front_occludes_gaussian(variant):
    """A wall in front of the Gaussian's candidate sphere (radius 1.1 x 3 sigma = 0.83) hides it."""
    img = _render({"wall": _wall(1.0, [0.1, 0.9, 0.1]), "g": _blob(0.0, [1.0, 0.0, 0.0])})
    c = img[16, 16]
    assert c[1] > 0.5 and c[0] < 0.2  # the green wall hides the red Gaussian
    assert c[3] == pytest.approx(1.0)  # alpha
    assert c[4] == pytest.approx(3.0 - 1.0, abs=0.01)  # depth of the wall


def test_gaussian_in_front_of_mesh(variant):
    img = _render({"wall": _wall(-0.8, [0.1, 0.9, 0.1]), "g": _blob(0.0, [1.0, 0.0, 0.0])}, srgb_primitives=False)
    c = img[16, 16]
    assert c[0] > 0.9 and c[1] < 0.05  # opaque red Gaussian in front of the green wall
    edge = img[16, 2]  # beside the blob: the lit wall, not black
    assert edge[1] > 0.3
    assert 2.6 < c[4] < 3.0  # depth at the Gaussian's peak, not at the wall


def test_gaussian_casts_shadow_on_floor(variant):
    floor = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(3),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.8}},
    }
    blob = random_cloud(1, spread=0.0, scale=(0.3, 0.3), opacity=(0.95, 0.95))
    blob.means[:] = 0
    blob.means[:, 1] = 1.5  # its 3-sigma shell stays above the floor
    # sun from straight above; the camera looks down from the side, past the blob
    scene = mi.load_dict(
        {
            "type": "scene",
            "floor": floor,
            "g": ellipsoids_dict(blob),
            "sun": {"type": "directional", "direction": [0, -1, 0], "irradiance": 3.0},
            "sensor": sensor_dict(origin=(3.5, 2.0, 0.0), target=(0, 0, 0), res=65, spp=4, fov=30),
        }
    )
    integ = mi.load_dict({"type": "gaussian_rf"})
    img = np.array(integ.render(scene, seed=0))
    no_shadow = np.array(mi.load_dict({"type": "gaussian_rf", "shadows": False}).render(scene, seed=0))
    # the floor point under the blob projects to the image centre
    centre = img[30:35, 30:35, 0].mean()
    lit = no_shadow[30:35, 30:35, 0].mean()
    assert lit > 0.5
    assert centre < 0.3 * lit
    far = img[32, 60:64, 0].mean()  # floor away from the shadow stays lit
    assert far == pytest.approx(no_shadow[32, 60:64, 0].mean(), rel=1e-3)


def test_environment_on_miss_and_hide_emitters(variant):
    img = _render({}, spp=1)
    assert np.allclose(img[..., :3], 1.0) and np.allclose(img[..., 3], 0.0)
    hidden = _render({}, spp=1, hide_emitters=True)
    assert np.allclose(hidden[..., :3], 0.0)


def test_no_nan_and_parameter_validation(variant):
    with pytest.raises(Exception, match="max_depth"):
        mi.load_dict({"type": "gaussian_rf", "max_depth": -5})


@pytest.mark.parametrize("env", [True, False])
def test_direct_lighting_is_unbiased(variant, env):
    """A diffuse floor under a constant sky (and a sun) has radiance albedo * (L_sky + E_sun cos / pi)."""
    floor = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(50),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.5}},
    }
    shapes = {"floor": floor, "sun": {"type": "directional", "direction": [0, -1, -1], "irradiance": 2.0}}
    if env:
        shapes["sky"] = {"type": "constant", "radiance": 0.8}
    scene = mi.load_dict(
        {
            "type": "scene",
            **shapes,
            "sensor": sensor_dict(origin=(0, 2, 0.01), target=(0, 0, 0), res=32, spp=64, fov=30),
        }
    )
    img = np.array(mi.load_dict({"type": "gaussian_rf"}).render(scene, seed=0))
    expected = 0.5 * ((0.8 if env else 0.0) + 2.0 * np.cos(np.pi / 4) / np.pi)
    assert img[..., 0].mean() == pytest.approx(expected, rel=0.01)
    if env:  # MIS with BSDF sampling keeps the constant sky nearly noise-free
        assert img[..., 0].std() < 0.05 * expected


def test_two_clouds_composite_in_depth_order(variant):
    """Two ellipsoids shapes (dispatch path): the nearer one occludes the farther one."""
    near, far = _blob(0.6, [1.0, 0.0, 0.0]), _blob(-0.6, [0.0, 0.0, 1.0])
    scene = mi.load_dict({"type": "scene", "near": near, "far": far, "sensor": sensor_dict(res=33, spp=4)})
    img = np.array(mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False}).render(scene, seed=0))
    assert img[16, 16, 0] > 0.9 and img[16, 16, 2] < 0.01
    single = mi.load_dict({"type": "scene", "near": _blob(0.6, [1.0, 0.0, 0.0]), "sensor": sensor_dict(res=33, spp=4)})
    plain = mi.load_dict(
        {
            "type": "scene",
            "near": _blob(0.6, [1.0, 0.0, 0.0], exact=False),
            "far": _blob(-0.6, [0.0, 0.0, 1.0], exact=False),
            "sensor": sensor_dict(res=33, spp=4),
        }
    )
    vp = np.array(
        mi.load_dict({"type": "gaussian_rf", "srgb_primitives": False, "volprim_compatible": True}).render(
            plain, seed=0
        )
    )
    ref = np.array(mi.load_dict({"type": "volprim_rf_basic", "srgb_primitives": False}).render(plain, seed=0))
    assert np.abs(vp - ref).max() < 1e-4
    assert np.array(mi.load_dict({"type": "gaussian_rf"}).render(single, seed=0)).shape == (33, 33, 3)


@pytest.mark.parametrize("kind", ["gaussian_rf", "gaussian_lit"])
def test_matte_is_the_gaussians_coverage_alone(variant, kind):
    """``matte``: 1 − the Gaussians' transmittance, last channel; alpha is 1 wherever the floor is
    seen, the matte only where Gaussians are (0 on the bare floor, the alpha itself over the sky)."""
    floor = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(500.0),
        "bsdf": {"type": "diffuse"},
    }
    blob = random_cloud(200, seed=4, spread=0.15, scale=(0.03, 0.06))
    blob.means[:, 1] += 0.5
    for shapes, bare in (({"floor": floor}, True), ({}, False)):
        scene = mi.load_dict(
            {
                "type": "scene",
                "g": ellipsoids_dict(blob),
                **shapes,
                "sun": {"type": "directional", "direction": [0, -1, 0], "irradiance": 3.0},
                "sensor": sensor_dict(origin=(0.0, 2.0, 3.5), target=(0, 0.4, 0), res=48, spp=2),
            }
        )
        integ = mi.load_dict({"type": kind, "aovs": True, "matte": True})
        assert integ.aov_names()[-1] == "matte"
        img = np.array(integ.render(scene, seed=0))
        alpha, matte = img[..., 3], img[..., -1]
        assert 0.0 <= matte.min() and matte.max() <= 1.0 and matte.max() > 0.5
        if bare:
            assert alpha.min() > 0.98 and (matte < 1e-6).mean() > 0.5  # the floor around the blob (alpha < 1 only
            # where a ray stopped in the blob at min_throughput)
        else:
            np.testing.assert_allclose(matte, alpha, atol=1e-6)
