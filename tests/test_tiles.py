"""Tiled camera rays (``mi_msdi/plugins/tiles.py`` and ``gaussian_rf``'s ``camera_rays="auto"``):
exact projected bounds, lists that hold every candidate a ray enters, the same image and
gradients as the BVH walk, and the exact reference."""

import numpy as np
import pytest
import torch

import mi_msdi

mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
import drjit as dr
import mitsuba as mi

from gaussian_reference import composite, quat_wxyz_to_matrix
from render_helpers import camera_rays, emitting_wall, pixel_mean, psnr, random_cloud, sensor_dict
from test_exact_gaussians import as_cloud, make_cloud
from mi_msdi.assets.gaussians import GaussianCloud
from mi_msdi.plugins import tiles
from mi_msdi.render.convert import ellipsoids_dict


def random_ellipsoids(n, seed=0, dist=(1.0, 4.0), size=(0.005, 0.4)):
    g = np.random.default_rng(seed)
    z = g.uniform(*dist, n)
    center = np.stack([g.uniform(-0.4, 0.4, n) * z, g.uniform(-0.4, 0.4, n) * z, z], 1)  # in a 45° view
    axes = np.exp(g.uniform(np.log(size[0]), np.log(size[1]), (n, 3)))
    q = g.normal(size=(n, 4))
    return center, axes, q / np.linalg.norm(q, axis=1, keepdims=True)


def rotations(q):
    """(N,4) xyzw -> (N,3,3), through the reference compositor's own (wxyz) conversion."""
    return quat_wxyz_to_matrix(np.asarray(q, np.float64)[:, [3, 0, 1, 2]])


def geometry(center, axes, q, position=np.zeros(3), frame=np.eye(3), extent=1.0):
    data = np.concatenate([center, axes / extent, q], 1).astype(np.float32)
    return tiles.candidate_geometry(mi.Float(data.ravel()), extent, position, frame)


def test_projected_bounds_are_the_exact_extremes():
    """Points on the ellipsoids' surfaces reach the bounds and never pass them; the whitening
    takes them to the unit sphere; the bound is below every point's distance."""
    c, a, q = random_ellipsoids(50)
    rot = rotations(q)
    geo = geometry(c, a, q, extent=3.0)
    g = np.random.default_rng(1)
    s = g.normal(size=(20000, 3))
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    for i in range(len(c)):
        p = c[i] + (s * a[i]) @ rot[i].T
        uv = p[:, :2] / p[:, 2:]
        lo, hi = geo["lo"][i], geo["hi"][i]
        assert np.all(uv >= lo - 1e-6) and np.all(uv <= hi + 1e-6)
        assert np.all(uv.min(0) - lo < 0.01 * (hi - lo)) and np.all(hi - uv.max(0) < 0.01 * (hi - lo))
        white = (p - geo["center"][i]) @ geo["whiten"][i].reshape(3, 3).T
        assert np.abs(np.linalg.norm(white, axis=1) - 1).max() < 1e-4
        assert geo["bound"][i] <= np.linalg.norm(p, axis=1).min() + 1e-6


def test_bounds_in_a_turned_camera_frame():
    """The same ellipsoids seen by a camera elsewhere, turned: bounds of the points' projections."""
    c, a, q = random_ellipsoids(20, seed=4)
    turn = rotations(np.array([[0.2, -0.4, 0.1, 0.9]]))[0]
    position = np.array([0.5, -0.3, 1.0])
    world = c @ turn.T + position  # the camera frame's points, placed in the world
    rot_world = np.einsum("ij,njk->nik", turn, rotations(q))
    # the world rotation as a quaternion (xyzw) via Mitsuba, through its matrix
    mq = dr.matrix_to_quat(
        mi.Matrix3f(*(mi.Float(rot_world[:, i, j].astype(np.float32)) for i in range(3) for j in range(3)))
    )
    qw = np.stack([np.array(mq[k]) for k in range(4)], 1)
    geo = geometry(world, a, qw, position, turn.T)  # frame rows: the camera's axes in the world
    ref = geometry(c, a, q)
    assert np.abs(geo["lo"] - ref["lo"]).max() < 1e-4 and np.abs(geo["hi"] - ref["hi"]).max() < 1e-4


def test_ellipsoids_around_or_behind_the_camera():
    c = np.array([[0.0, 0.0, 0.05], [0.0, 0.0, -2.0], [0.3, 0.0, 1.0]])
    geo = geometry(c, np.full((3, 3), 0.1), np.tile([0.0, 0.0, 0.0, 1.0], (3, 1)))
    assert np.all(geo["lo"][0] == -np.inf) and np.all(geo["hi"][0] == np.inf)  # reaches the camera plane
    assert np.all(geo["lo"][1] > geo["hi"][1])  # wholly behind: nowhere
    assert np.all(np.isfinite(geo["lo"][2])) and geo["lo"][2, 0] < 0.3 < geo["hi"][2, 0]


def test_each_ray_finds_every_candidate_it_enters_in_its_tile_front_to_back():
    c, a, q = random_ellipsoids(400, seed=2, size=(0.005, 0.2))
    g = np.random.default_rng(3)
    d = np.stack([g.uniform(-0.5, 0.5, 3000), g.uniform(-0.5, 0.5, 3000), np.ones(3000)], 1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = d[:, 0] / d[:, 2], d[:, 1] / d[:, 2]
    grid = tiles.grid_for(u.min(), u.max(), v.min(), v.max(), 64, 64, 8)
    lists = tiles.bin_candidates(geometry(c, a, q), grid)
    tx = np.clip(np.floor((u - grid.u0) / grid.du), 0, grid.gx - 1).astype(int)
    ty = np.clip(np.floor((v - grid.v0) / grid.dv), 0, grid.gy - 1).astype(int)
    rot = rotations(q)
    ow = np.einsum("nji,nj->ni", rot, -c) / a  # whitened origin (camera at 0)
    dw = np.einsum("nji,mj->mni", rot, d) / a[None]
    A, B = (dw * dw).sum(-1), (dw * ow[None]).sum(-1)
    disc = B * B - A * ((ow * ow).sum(-1) - 1)[None]
    entered = disc > 0
    t_entry = (-B - np.sqrt(np.maximum(disc, 0))) / A
    assert entered.any(1).mean() > 0.3 and entered.sum() > 3000
    for m in range(len(d)):
        t = ty[m] * grid.gx + tx[m]
        listed = lists.index[lists.start[t] : lists.start[t + 1]]
        assert set(np.nonzero(entered[m])[0]) <= set(listed.tolist())
        assert np.all(np.diff(lists.bound[listed]) >= 0)
        assert np.all(lists.bound[entered[m]] <= t_entry[m, entered[m]] + 1e-5)
    assert lists.start[-1] < 0.1 * grid.count * len(c)  # a small share of all (tile, candidate) pairs


def clouds_scene(env=True, surfaces=False, duplicates=0):
    small = random_cloud(300, seed=1, spread=0.3, scale=(0.004, 0.01), degree=3)
    if duplicates:  # twins enter together: the walk composites one of each pair, the tiles both
        small = GaussianCloud(
            *(
                torch.cat([f, f[:duplicates]])
                for f in (small.means, small.quats, small.scales, small.opacities, small.sh)
            )
        )
    large = random_cloud(100, seed=2, spread=0.5, scale=(0.03, 0.08), degree=1)
    extra = {"env": {"type": "constant", "radiance": 0.3}} if env else {}
    if surfaces:  # a wall through the cloud, a floor and a light: shaded, shadowed by the Gaussians
        extra.update(
            {
                "wall": {
                    "type": "rectangle",
                    "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.7, 0.5, 0.3]}},
                    "to_world": mi.ScalarTransform4f().translate([0, 0, -0.1]).scale(0.8),
                },
                "floor": {
                    "type": "rectangle",
                    "to_world": mi.ScalarTransform4f().translate([0, -0.5, 0]).rotate([1, 0, 0], -90),
                },
                "light": {"type": "point", "position": [1.0, 2.0, 2.0], "intensity": {"type": "rgb", "value": 4.0}},
            }
        )
    return mi.load_dict(
        {
            "type": "scene",
            "a": ellipsoids_dict(small),
            "b": ellipsoids_dict(large),
            **extra,
            "sensor": sensor_dict(origin=(0.2, 0.3, 2.0), res=40, spp=4),
        }
    )


@pytest.mark.parametrize(
    "options,surfaces",
    [({"aovs": True, "matte": True}, False), ({"hide_emitters": True}, False), ({"aovs": True}, True)],
)
def test_tiles_render_the_walks_image(options, surfaces):
    scene = clouds_scene(surfaces=surfaces)
    walk = np.array(
        mi.render(scene, integrator=mi.load_dict({"type": "gaussian_rf", "camera_rays": "walk", **options}))
    )
    tiled = np.array(mi.render(scene, integrator=mi.load_dict({"type": "gaussian_rf", **options})))
    assert walk[..., :3].mean() > 0.05
    for ch in range(walk.shape[-1]):  # radiance, alpha, depth, matte
        if not surfaces:
            assert psnr(walk[..., ch], tiled[..., ch], 1.0 if ch != 4 else 3.0) > 120
        else:  # a ray in a few thousand composites a candidate entered within float32 steps of the wall, or not
            # (which rays depends on the host's CPU and its vector width: the eighteenth session's host
            # gave > 75 dB, an AMD EPYC without AVX-512 2 of 1,600 pixels off by 0.011: 70.7 dB)
            assert np.mean(np.abs(walk[..., ch] - tiled[..., ch]) > 1e-5) < 0.005
            assert np.abs(walk[..., ch] - tiled[..., ch]).max() < 0.05  # a share of one sample of four
            assert psnr(walk[..., ch], tiled[..., ch], 1.0 if ch != 4 else 3.0) > 65


@pytest.mark.parametrize("max_depth", [64, -1])
def test_tiles_give_the_walks_gradients(max_depth):
    """The tiled forward records the composited Gaussians; the adjoint replays them (and finds
    the wall behind apart from the Gaussians, as the forward did). Unbounded (-1), no record is
    kept and the adjoint pass walks against its own primal pass, not the tiles' radiance (here with
    twin Gaussians; the case that tells the two apart is the human's, below)."""
    grads = {}
    for mode in ("walk", "auto"):
        scene = clouds_scene(env=False, surfaces=True, duplicates=150 if max_depth == -1 else 0)
        params = mi.traverse(scene)
        keys = [k for k in params.keys() if k.split(".")[-1] in ("opacities", "sh_coeffs", "gaussians")]
        keys.append("wall.bsdf.reflectance.value")
        for k in keys:
            dr.enable_grad(params[k])
        params.update()
        integ = mi.load_dict({"type": "gaussian_rf", "camera_rays": mode, "max_depth": max_depth})
        img = mi.render(scene, params, integrator=integ, seed=3)
        weights = mi.TensorXf(np.random.default_rng(0).uniform(size=img.shape).astype(np.float32))
        dr.backward(dr.mean(img * weights))  # linear: the same adjoint input whatever the image
        grads[mode] = {k: np.array(dr.grad(params[k])) for k in keys}
    for k, g in grads["walk"].items():
        assert np.abs(g).max() > 0
        assert np.abs(g - grads["auto"][k]).max() <= 1e-5 * np.abs(g).max(), k


@pytest.mark.parametrize("dist,degree", [(1.0, 0), (3.0, 3), (5.0, 1)])
def test_tiles_match_the_exact_reference(dist, degree):
    """σ 4 mm - 5 cm, 150 overlapping Gaussians at 1-5 m, through the camera: >= 50 dB per pixel."""
    arrays = make_cloud(150, degree=degree, seed=int(dist))
    sensor = sensor_dict(origin=(0.1, 1.1, -dist), target=(0.0, 1.0, 0.0), res=40, spp=2, fov=12 * 3 / dist)
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays)), "sensor": sensor})
    integ = mi.load_dict({"type": "gaussian_rf", "max_depth": -1})
    img = np.array(mi.render(scene, integrator=integ, seed=0)).reshape(-1, 3)
    o, d, pixel = camera_rays(integ, scene, seed=0)
    ref = pixel_mean(composite(o, d, *arrays), pixel, len(img))
    assert ref.mean() > 0.05
    assert psnr(img, ref, 1.0) >= 50


def test_tiles_match_the_exact_reference_with_a_surface_behind():
    """An emitting wall through the back of the cloud: Gaussians behind it are not composited."""
    arrays = make_cloud(100, degree=2, seed=5)
    emit = np.array([0.2, 0.5, 0.8])
    wall = emitting_wall(0.1, emit.tolist())
    sensor = sensor_dict(origin=(0.0, 1.0, -3.0), target=(0.0, 1.0, 0.0), res=40, spp=2, fov=10)
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays)), "wall": wall, "sensor": sensor})
    integ = mi.load_dict({"type": "gaussian_rf", "max_depth": -1})
    img = np.array(mi.render(scene, integrator=integ, seed=0)).reshape(-1, 3)
    o, d, pixel = camera_rays(integ, scene, seed=0)
    t_wall = (0.1 - o[:, 2]) / d[:, 2]
    ref = composite(o, d, *arrays, t_surface=t_wall, surface_radiance=np.broadcast_to(emit, o.shape))
    assert psnr(img, pixel_mean(ref, pixel, len(img)), 1.0) >= 50


def test_too_many_entries_fall_back_to_the_walk(monkeypatch):
    scene = clouds_scene()
    walk = np.array(mi.render(scene, integrator=mi.load_dict({"type": "gaussian_rf", "camera_rays": "walk"})))
    monkeypatch.setattr(tiles, "ENTRY_LIMIT", 10)
    assert tiles.bin_candidates(geometry(*random_ellipsoids(50)), tiles.Grid(-1, -1, 0.1, 0.1, 20, 20)) is None
    fallback = np.array(mi.render(scene, integrator=mi.load_dict({"type": "gaussian_rf"})))
    assert np.array_equal(walk, fallback)


def test_a_small_k_buffer_breaks_the_entry_order():
    """What the k-buffer is for: with k = 1 candidates go in list order (a lower bound of their
    entry), far from the reference on an overlapping cloud; with the default k, exact."""
    arrays = make_cloud(150, degree=1, seed=3)
    sensor = sensor_dict(origin=(0.1, 1.1, -3.0), target=(0.0, 1.0, 0.0), res=32, spp=1, fov=12)
    scene = mi.load_dict({"type": "scene", "g": ellipsoids_dict(as_cloud(arrays)), "sensor": sensor})
    scores = {}
    for k in (1, 32):
        integ = mi.load_dict({"type": "gaussian_rf", "max_depth": -1, "k_buffer": k})
        img = np.array(mi.render(scene, integrator=integ, seed=0)).reshape(-1, 3)
        o, d, pixel = camera_rays(integ, scene, seed=0)
        scores[k] = psnr(img, pixel_mean(composite(o, d, *arrays), pixel, len(img)), 1.0)
    assert scores[32] >= 50 and scores[1] < 45, scores


def test_camera_rays_option_is_checked():
    with pytest.raises(RuntimeError, match='"camera_rays" must be "auto" or "walk"'):  # Mitsuba wraps it
        mi.load_dict({"type": "gaussian_rf", "camera_rays": "raster"})


def test_gradients_through_the_human_are_the_walks_when_unbounded(mannequin):
    """``max_depth=-1`` keeps no hit record; the adjoint pass must not then walk against the tiles'
    radiance (the procedural human's near-coincident candidates are composited differently by the
    walk: that mix was 2 % off on root y in ``bench/exact_gaussians.py --fd-only``)."""
    from render_helpers import HumanFD

    fd = HumanFD(mannequin, count=3000, res=24, spp=2)
    tiled = fd.ad()
    walk = mi.load_dict({"type": "gaussian_rf", "max_depth": -1, "camera_rays": "walk"})
    fd.renderer.integrator = fd.renderer.grad_integrator = walk
    walked = fd.ad()
    assert tiled.abs().max() > 0
    assert (tiled - walked).abs().max() <= 1e-4 * walked.abs().max()
