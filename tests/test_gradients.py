"""Finite differences vs AD through the torch bridge (one seed for primal and adjoint)."""

import numpy as np
import pytest
import torch

import drjit as dr
import mitsuba as mi
from mi_msdi.render.bridge import GaussianRenderer
from mi_msdi.render.cameras import Camera
from render_helpers import random_cloud

RES = 32


def _renderer(cloud, shapes=None, integrator=None, extent=5.0):
    cam = Camera((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), fov=45, width=RES, height=RES)
    return GaussianRenderer(
        {"g": cloud}, [cam], shapes=shapes, spp=4, extent=extent, integrator=integrator or {"type": "gaussian_rf"}
    )


def _weights(channels=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(RES, RES, channels, generator=g)


def _check(loss_fn, x, indices, eps, rel=0.05):
    x = x.detach().clone().requires_grad_()
    loss_fn(x).backward()
    ad = x.grad.reshape(-1)
    flat = x.detach().reshape(-1)
    for i in indices:
        xp, xm = flat.clone(), flat.clone()
        xp[i] += eps
        xm[i] -= eps
        with torch.no_grad():
            fd = (loss_fn(xp.reshape(x.shape)) - loss_fn(xm.reshape(x.shape))).item() / (2 * eps)
        assert abs(fd) > 1e-3, f"component {i}: gradient too small to compare ({fd})"
        # relative error <= rel, with a floor of 1 % of the largest component for tiny ones
        tol = rel * abs(fd) + 0.01 * ad.abs().max().item()
        assert abs(ad[i].item() - fd) <= tol, f"component {i}: AD {ad[i].item():.5f} vs FD {fd:.5f}"


@pytest.fixture(scope="module")
def sparse():
    # sparse: overlapping shells change their entry order under perturbation (jagged loss)
    cloud = random_cloud(6, seed=4, spread=0.5, scale=(0.04, 0.07), degree=1)
    return cloud, _renderer(cloud), _weights()


@pytest.mark.parametrize(
    "field,eps,idx",
    [
        ("means", 5e-3, list(range(18))),
        ("scales", 5e-3, [0, 1, 5]),
        ("opacities", 5e-3, [0, 1, 2]),
        ("sh", 2e-2, [0, 1, 2, 5]),
    ],
)
def test_gaussian_parameter_gradients(sparse, field, eps, idx):
    _check_field(*sparse, field, eps, idx)


def _check_field(cloud, r, w, field, eps, idx):
    """FD vs AD of a weighted image sum with respect to one field of cloud ``g``."""

    def loss(x):
        img = r.render(r.cloud_inputs("g", **{field: x}), seed=7)
        return (img[..., :3] * w).sum()

    _check(loss, getattr(cloud, field), idx, eps)


def test_quaternion_gradients_normalised_in_torch(sparse):
    cloud, r, w = sparse
    q = cloud.quats * 1.7  # unnormalised input: the bridge normalises in torch

    def loss(x):
        return (r.render(r.cloud_inputs("g", quats=x), seed=7)[..., :3] * w).sum()

    _check(loss, q, [0, 1, 5], 1e-2)


def test_mesh_albedo_gradient():
    cloud = random_cloud(3, seed=1, spread=0.3, scale=(0.1, 0.15), opacity=(0.3, 0.5))
    wall = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().translate([0, 0, -0.8]).scale(1.5),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.4, 0.3]}},
    }
    sun = {"type": "directional", "direction": [0.3, -0.2, -1.0], "irradiance": 2.0}
    r = _renderer(cloud, shapes={"wall": wall, "sun": sun})
    key = "wall.bsdf.reflectance.value"
    assert key in r.keys()
    w = _weights(seed=3)

    def loss(x):
        return (r.render({key: x}, seed=2)[..., :3] * w).sum()

    _check(loss, torch.tensor([0.5, 0.4, 0.3]), [0, 1, 2], 1e-2, rel=0.02)


def test_srgb_primitives_gradients_are_exact(sparse):
    """Our per-primitive sRGB conversion differentiates correctly (volprim_rf_basic's is ~5x off)."""
    cloud, _, w = sparse
    r = _renderer(cloud, integrator={"type": "gaussian_rf", "srgb_primitives": True})

    def loss(x):
        return (r.render(r.cloud_inputs("g", sh=x), seed=7)[..., :3] * w).sum()

    _check(loss, cloud.sh, [0, 1, 2], 2e-2)


def test_two_states_before_one_backward(sparse):
    """Rendering two poses then one backward gives the sum of each pose's own gradient."""
    cloud, r, w = sparse
    a = cloud.means.clone().requires_grad_()
    b = (cloud.means + torch.tensor([0.2, 0.0, 0.0])).requires_grad_()
    (
        (r.render(r.cloud_inputs("g", means=a), seed=1)[..., :3] * w).sum()
        + (r.render(r.cloud_inputs("g", means=b), seed=1)[..., :3] * w).sum()
    ).backward()
    for x in (a, b):
        y = x.detach().clone().requires_grad_()
        (r.render(r.cloud_inputs("g", means=y), seed=1)[..., :3] * w).sum().backward()
        torch.testing.assert_close(x.grad, y.grad, rtol=1e-4, atol=1e-5)


def test_bridge_rejects_bad_inputs(sparse):
    cloud, r, _ = sparse
    with pytest.raises(KeyError, match="unknown scene parameter"):
        r.render({"nope": torch.zeros(3)})
    with pytest.raises(ValueError, match="NaN"):
        r.render(r.cloud_inputs("g", means=cloud.means * float("nan")))


def test_image_loss_reaches_joint_rotation_and_root_translation(mannequin):
    """Body -> binding -> renderer: FD vs AD for the root translation and one joint rotation.

    A sparse human (Gaussians >= 20 cm apart, isotropic 3 cm, shells at 5 sigma) keeps the
    loss smooth: overlapping shells change their entry order under perturbation.
    """
    import dataclasses

    from mi_msdi.assets.gaussians import GaussianCloud
    from mi_msdi.assets.human import GaussianHuman, procedural_human
    from mi_msdi.body.motion import Motion

    cloud, binding = procedural_human(mannequin, count=3000, seed=0)
    pts, keep = cloud.means.numpy(), []
    for i in range(len(pts)):
        if all(np.linalg.norm(pts[i] - pts[j]) > 0.2 for j in keep):
            keep.append(i)
    idx = torch.tensor(keep)
    sub = cloud.subset(idx)
    sub.opacities = torch.full((len(idx),), 0.7)
    b = dataclasses.replace(
        binding,
        face=binding.face[idx],
        bary=binding.bary[idx],
        disp=binding.disp[idx],
        res=binding.res[idx],
        rot=binding.rot[idx],
        scale=torch.full((len(idx), 3), 0.03),
        rest_area=binding.rest_area[idx],
    )
    human = GaussianHuman(mannequin, sub, b)
    X0 = Motion.rest(1, transl=(0.0, mannequin.floor_offset(), 0.0)).X
    cam = Camera((0.0, 1.0, 3.2), (0.0, 0.9, 0.0), fov=40, width=64, height=64)
    m, q, s = human.pose(X0)
    r = GaussianRenderer({"human": GaussianCloud(m[0], q[0], s[0], sub.opacities, sub.sh)}, [cam], spp=16, extent=5.0)
    w = torch.rand(64, 64, 3, generator=torch.Generator().manual_seed(5))

    def loss(X):
        m, q, s = human.pose(X)
        img = r.render(r.cloud_inputs("human", means=m[0], quats=q[0], scales=s[0]), seed=3)
        return (img[..., :3] * w).sum()

    # root translation x, y and two 6D entries of the left shoulder (joint 16)
    left_shoulder = 9 + (16 - 1) * 6
    _check(loss, X0, [0, 1], 5e-3, rel=0.05)
    _check(loss, X0, [left_shoulder + 1, left_shoulder + 2], 1e-2, rel=0.05)


def test_gradients_with_two_clouds():
    a = random_cloud(3, seed=11, spread=0.5, scale=(0.04, 0.07))
    b = random_cloud(3, seed=12, spread=0.5, scale=(0.04, 0.07))
    b.means += torch.tensor([0.0, 0.0, -0.5])
    cam = Camera((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), fov=45, width=RES, height=RES)
    r = GaussianRenderer({"a": a, "b": b}, [cam], spp=4, extent=5.0)
    w = _weights(seed=1)

    def loss(x):
        return (
            r.render({**r.cloud_inputs("a", means=x), **r.cloud_inputs("b", opacities=b.opacities)}, seed=7)[..., :3]
            * w
        ).sum()

    _check(loss, a.means, list(range(9)), 5e-3)


def test_gradients_with_aov_channels(sparse):
    """Renders with alpha/depth AOVs still differentiate (the adjoint uses the RGB channels)."""
    cloud, _, w = sparse
    r = _renderer(cloud, integrator={"type": "gaussian_rf", "aovs": True})
    plain = _renderer(cloud)  # fresh: earlier tests left other parameters of the fixture's scene perturbed

    def loss(renderer, x):
        img = renderer.render(renderer.cloud_inputs("g", means=x), seed=7)
        return (img[..., :3] * w).sum()

    a = cloud.means.clone().requires_grad_()
    loss(r, a).backward()
    b = cloud.means.clone().requires_grad_()
    loss(plain, b).backward()
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-5, atol=1e-6)
    assert r.render(r.cloud_inputs("g", means=cloud.means), seed=7).shape[-1] == 5


def _grads(integrator, scene, params, key, w, seed=3):
    import drjit as dr

    dr.enable_grad(params[key])
    integrator.render_backward(scene, params, w, seed=seed, spp=4)
    g = np.array(dr.grad(params[key]))
    dr.disable_grad(params[key])
    return g


def test_the_integrator_holds_configuration_only_and_a_render_before_backward_changes_nothing():
    """render() and render_backward() leave the integrator's attributes as they were, and the
    gradients of a backward pass are the same with or without a render() before it, at that
    state or another (the record travels between the passes as their state, not on the plugin)."""
    from mi_msdi.render.convert import ellipsoids_dict
    from render_helpers import sensor_dict

    cloud = random_cloud(6, seed=4, spread=0.5, scale=(0.04, 0.07), degree=1)
    scene = mi.load_dict(
        {"type": "scene", "g": ellipsoids_dict(cloud, extent=5.0), "sensor": sensor_dict(res=RES, spp=4)}
    )
    params = mi.traverse(scene)
    w = mi.TensorXf(np.random.default_rng(0).random((RES, RES, 3)).astype(np.float32))
    integrator = mi.load_dict({"type": "gaussian_rf"})
    before = {k: repr(v) for k, v in vars(integrator).items()}
    alone = _grads(integrator, scene, params, "g.sh_coeffs", w)
    integrator.render(scene, seed=3, spp=4)
    after_render = _grads(integrator, scene, params, "g.sh_coeffs", w)
    np.testing.assert_allclose(alone, after_render, rtol=1e-5, atol=1e-7)  # (atomic accumulation order)
    assert {k: repr(v) for k, v in vars(integrator).items()} == before
    # render at state A, move the Gaussians (state B), then backward: B's gradient, as a fresh integrator's
    integrator.render(scene, seed=3, spp=4)
    params["g.data"] = params["g.data"] + 0.05  # the candidate spheres and the Gaussians together
    params["g.gaussians"] = params["g.gaussians"] + 0.05
    params.update()
    moved = _grads(integrator, scene, params, "g.sh_coeffs", w)
    fresh = _grads(mi.load_dict({"type": "gaussian_rf"}), scene, params, "g.sh_coeffs", w)
    np.testing.assert_allclose(moved, fresh, rtol=1e-5, atol=1e-7)
    assert not np.allclose(alone, moved)
    with pytest.raises(Exception, match="reuse_primal"):  # the option is gone; Mitsuba names it
        mi.load_dict({"type": "gaussian_rf", "reuse_primal": False})


def test_the_adjoint_replays_the_primal_walk_with_the_gradients_of_a_fresh_walk(monkeypatch):
    """render_backward()'s primal pass records which Gaussians each ray composited and its adjoint
    pass replays that list instead of walking the BVH again: on two Gaussian shapes (2-60 mm) in front of a lit mesh, the
    gradients of every Gaussian parameter and of the mesh's albedo equal those of an adjoint pass
    that walks the BVH (a record too large for HIT_RECORD_LIMIT), and the adjoint kernel is the
    replaying loop (its label in the kernels' IR, through Dr.Jit's kernel history)."""
    import mi_msdi.plugins.gaussian_rf as rf
    from mi_msdi.render.convert import ellipsoids_dict
    from render_helpers import sensor_dict

    a = random_cloud(40, seed=4, spread=0.4, scale=(0.01, 0.06), degree=1)
    b = random_cloud(40, seed=5, spread=0.4, scale=(0.004, 0.02), degree=1)
    scene = mi.load_dict(
        {
            "type": "scene",
            "a": ellipsoids_dict(a),
            "b": ellipsoids_dict(b),
            "wall": {
                "type": "rectangle",
                "to_world": mi.ScalarTransform4f().translate([0, 0, -1]).scale(2),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.6, 0.5, 0.4]}},
            },
            "light": {"type": "point", "position": [0, 1, 2], "intensity": {"type": "rgb", "value": 8.0}},
            "sensor": sensor_dict(res=RES, spp=4),
        }
    )
    params = mi.traverse(scene)
    keys = ["a.gaussians", "a.opacities", "a.sh_coeffs", "b.gaussians", "b.sh_coeffs", "wall.bsdf.reflectance.value"]
    w = mi.TensorXf(np.random.default_rng(0).random((RES, RES, 3)).astype(np.float32))

    def grads(integrator):
        integrator.render(scene, seed=3, spp=4)
        for k in keys:
            dr.enable_grad(params[k])
        integrator.render_backward(scene, params, w, seed=3, spp=4)
        out = {k: np.array(dr.grad(params[k])) for k in keys}
        for k in keys:
            dr.disable_grad(params[k])
        return out

    integrator = mi.load_dict({"type": "gaussian_rf"})
    replayed, ir_replayed = grads(integrator), _backward_ir(integrator, scene, params, w, "a.sh_coeffs")
    monkeypatch.setattr(rf, "HIT_RECORD_LIMIT", 0)
    walked, ir_walked = grads(integrator), _backward_ir(integrator, scene, params, w, "a.sh_coeffs")
    for k in keys:
        assert np.abs(walked[k]).max() > 0, k
        np.testing.assert_allclose(replayed[k], walked[k], rtol=2e-4, atol=2e-5 * np.abs(walked[k]).max(), err_msg=k)
    assert "Gaussian compositing, replayed (Backward)" in ir_replayed  # no BVH walk, no candidate tests
    assert "replayed" not in ir_walked and "Gaussian compositing (Backward)" in ir_walked


def _backward_ir(integrator, scene, params, w, key="g.sh_coeffs") -> str:
    """The IR of the kernels render_backward() launches (Dr.Jit's kernel history): public
    behaviour, no private state."""
    import gc

    dr.enable_grad(params[key])
    gc.collect()  # work other tests left scheduled runs now, not inside the history
    dr.eval()
    dr.sync_thread()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()  # clear
        integrator.render_backward(scene, params, w, seed=3, spp=4)
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
        dr.disable_grad(params[key])
    return "".join(k["ir"].read() if hasattr(k.get("ir"), "read") else str(k.get("ir", "")) for k in history)


@pytest.fixture(scope="module")
def overlapping():
    """At the default extent 3 (the continuous kernel needs no larger one), overlapping shells."""
    cloud = random_cloud(12, seed=8, spread=0.25, scale=(0.05, 0.12), degree=1)
    return cloud, _renderer(cloud, extent=3.0), _weights(seed=1)


@pytest.mark.parametrize(
    "field,eps,idx",
    [
        ("means", 2e-3, [0, 1, 2, 4, 9, 13]),
        ("scales", 2e-3, [0, 1, 5, 7]),
        ("quats", 5e-4, [0, 1, 2, 3, 6]),
        ("opacities", 5e-3, [0, 1, 2]),
        ("sh", 2e-2, [0, 1, 2, 5]),
    ],
)
def test_gradients_at_the_default_extent(overlapping, field, eps, idx):
    """Rotations need a small step: a rotation turns a candidate (the Gaussian's own shell) and
    with it the entry order of overlapping shells; here an order swap lies 7e-4 from quaternion
    component 6 (FD at 5e-3: 0.376 against AD 0.293, a jump of 8e-4 in the loss; at 5e-4 and
    2.5e-4: 0.294)."""
    _check_field(*overlapping, field, eps, idx)


@pytest.mark.integration
def test_image_loss_through_the_dense_procedural_human_matches_float64_differences(mannequin):
    """At the default settings (extent 3, the procedural human's thin overlapping Gaussians) the
    loss jumps where shells swap compositing order or a ray's throughput crosses its cut-off, so
    float32 finite differences of the image do not converge (bench/exact_gaussians.py --fd-only).
    AD of ``gaussian_rf`` must be the derivative of the smooth pieces: on the rays where float64
    central differences (body, binding and the exact compositor of tests/gaussian_reference.py, on
    the very rays the renderer traced) agree at two steps, AD with the other pixels weighted 0
    equals the sum of those differences."""
    from render_helpers import HumanFD

    fd = HumanFD(mannequin, count=3000, res=24, spp=2)
    with torch.no_grad():
        assert np.abs(fd.image(fd.X0).numpy().reshape(-1, 3) - fd.reference).max() < 0.02  # the same image
    top = fd.ad().abs().max().item()
    # root x, y, z; pelvis orientation; left hip, knee and shoulder (joints 1, 4, 16)
    for i in (0, 1, 2, 4, 9 + 1, 9 + 3 * 6 + 1, 9 + 15 * 6 + 1):
        r = fd.smooth(i)
        assert r["smooth"] > 0.8, f"X[{i}]: only {r['smooth']:.0%} of the rays without a jump within 1e-5"
        assert abs(r["ad"] - r["fd"]) <= 0.05 * abs(r["fd"]) + 0.01 * top, f"X[{i}]: {r}"


def test_render_views_gives_the_bridges_pixels_for_every_view_with_one_scene_update(monkeypatch):
    """The previews' primal path: each sensor's image equals render()'s for the same inputs and
    seed, the scene is updated once for all the views, and a backward pending from render() at
    another pose still gets that pose's gradient."""
    cloud = random_cloud(6, seed=4, spread=0.5, scale=(0.04, 0.07), degree=1)
    cams = [
        Camera((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), fov=45, width=RES, height=RES),
        Camera((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), fov=45, width=RES, height=RES),
    ]
    r = GaussianRenderer({"g": cloud}, cams, spp=4, extent=5.0, aovs=True)
    moved = r.cloud_inputs("g", means=cloud.means + torch.tensor([0.05, 0.0, 0.0]))
    with torch.no_grad():
        each = [r.render(moved, sensor=i, seed=7).numpy() for i in range(2)]
    a = cloud.means.clone().requires_grad_()
    pending = (r.render(r.cloud_inputs("g", means=a), seed=1)[..., :3] * _weights()).sum()
    updates = []
    real_update = type(r.params).update
    monkeypatch.setattr(type(r.params), "update", lambda self: updates.append(1) or real_update(self))
    views = r.render_views(moved, seed=7)
    monkeypatch.undo()
    assert len(updates) == 1 and len(views) == 2 and views[0].shape == (RES, RES, each[0].shape[-1])
    for got, want in zip(views, each):
        np.testing.assert_array_equal(got, want)
    assert not np.array_equal(views[0], views[1])
    pending.backward()  # the adjoint restores the pose it was rendered at
    b = cloud.means.clone().requires_grad_()
    (r.render(r.cloud_inputs("g", means=b), seed=1)[..., :3] * _weights()).sum().backward()
    torch.testing.assert_close(a.grad, b.grad, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="NaN"):
        r.render_views(r.cloud_inputs("g", means=cloud.means * float("nan")))
