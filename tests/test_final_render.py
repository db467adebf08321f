import json
import os

import numpy as np
import torch
import pytest

import mitsuba as mi
from mi_msdi.render.convert import ellipsoids_dict
from mi_msdi.render.images import aces_filmic, linear_to_srgb, read_exr, srgb_to_linear, view_transform, write_exr
from render_helpers import random_cloud, sensor_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_colour_transforms_match_colour_science_reference():
    import colour

    x = np.array([0.0, 0.0031308, 0.18, 0.5, 1.0])
    np.testing.assert_allclose(linear_to_srgb(x), colour.models.eotf_inverse_sRGB(x), atol=1e-6)  # float32 images
    np.testing.assert_allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-6)
    assert float(linear_to_srgb(np.array([0.18]))[0]) == pytest.approx(0.46135612950044164, abs=1e-6)
    # the filmic curve: monotonic, 0 -> 0, rolls highlights off below 1
    f = aces_filmic(np.array([0.0, 0.18, 1.0, 4.0, 100.0]))
    assert f[0] == 0 and np.all(np.diff(f) > 0) and f[-1] <= 1.0 and f[3] < 1.0
    assert view_transform(np.array([[4.0, 4.0, 4.0]]), "srgb").max() == 1.0  # plain encode clips
    assert view_transform(np.array([[4.0, 4.0, 4.0]]), "filmic").max() < 1.0
    assert view_transform(np.array([[0.1, 0.1, 0.1]]), "srgb", exposure=1.0)[0, 0] == pytest.approx(
        linear_to_srgb(np.array([0.2]))[0]
    )
    with pytest.raises(ValueError, match="view transform"):
        view_transform(x, "log")


def test_lit_gaussians_cast_shadow_on_floor_and_exr_reads_back(variant, tmp_path):
    floor = {
        "type": "rectangle",
        "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(3),
        "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.7}},
    }
    blob = random_cloud(1, spread=0.0, scale=(0.3, 0.3), opacity=(0.95, 0.95))
    blob.means[:] = 0
    blob.means[:, 1] = 1.5
    base = {
        "type": "scene",
        "floor": floor,
        "sun": {"type": "directional", "direction": [0, -1, 0], "irradiance": 3.0},
        "sky": {"type": "constant", "radiance": 0.2},
        "sensor": sensor_dict(origin=(3.5, 2.0, 0.0), target=(0, 0, 0), res=65, spp=16, fov=30),
    }
    integ = mi.load_dict({"type": "gaussian_lit", "aovs": True})
    with_blob = np.array(integ.render(mi.load_dict({**base, "g": ellipsoids_dict(blob)}), seed=0))
    without = np.array(integ.render(mi.load_dict(base), seed=0))
    assert np.isfinite(with_blob).all()
    under = with_blob[30:35, 30:35, 0].mean()
    assert under < 0.5 * without[30:35, 30:35, 0].mean()  # the Gaussian's shadow darkens the floor
    # the lit blob itself is visible and brighter on its sunlit top than a black occluder
    assert with_blob[..., 3].max() == pytest.approx(1.0)
    write_exr(str(tmp_path / "f.exr"), with_blob)
    ch = read_exr(str(tmp_path / "f.exr"))
    assert set(ch) == {"R", "G", "B", "A", "depth"}
    np.testing.assert_array_equal(ch["R"], with_blob[..., 0])


def test_lit_human_receives_light(variant):
    scene = mi.load_file(os.path.join(ROOT, "scenes", "studio.xml"), spp=4, res=48, count=3000, aovs="true")
    img = np.array(mi.render(scene))
    assert img.shape == (48, 48, 5) and np.isfinite(img).all()
    assert img[..., 3].max() == pytest.approx(1.0) and img[..., :3].mean() > 0.05


def _standing_still(run, dst):
    """A copy of the run whose motion is one fixed pose (the rest pose at the plan's start, facing
    the plan's heading) for 4 frames: renders of it do not depend on what the prior sampled."""
    import shutil

    from mi_msdi.body.models import load_body
    from mi_msdi.body.motion import Motion, load_motion, save_motion
    from mi_msdi.body.rotations import axis_angle_to_6d

    shutil.copytree(run, dst)
    plan = json.load(open(os.path.join(dst, "plan.json")))
    pelvis, heading = torch.tensor(plan["pelvis"][0], dtype=torch.float32), float(plan["heading"][0])
    transl = pelvis - load_body("mannequin").rest_joints()[0].float()
    orient = axis_angle_to_6d(torch.tensor([0.0, heading, 0.0]))
    rest = axis_angle_to_6d(torch.zeros(21, 3)).reshape(-1)
    X = torch.cat([transl, orient, rest])[None].repeat(4, 1)
    save_motion(Motion(X, betas=load_motion(os.path.join(dst, "motion.npz")).betas), os.path.join(dst, "motion.npz"))
    return dst


def _check_denoising(run, tmp_path):
    """At 4 spp the denoised lower half of the frame (floor and table) is >= 3x closer to a 128-spp
    render than the noisy one (RMSE 0.0288 -> 0.0087 = 3.3x on the fixed pose; without denoising,
    1x), and the silhouettes stay as sharp as at 128 spp. Over all of those pixels, on a fixed pose:
    the former check took the 4 flattest 6x6 patches, whose ratio (2.0-6.4x per patch) moved with
    the sampled pose's shadow."""
    from mi_msdi.render.final import FinalOptions, render_final

    opts = dict(camera="default", frames="0:1", count=1500, res=48, aspect=1.0, progress=False)
    dn = render_final(FinalOptions(run, out=str(tmp_path / "dn"), spp=4, **opts), log=lambda m: None)
    ref = render_final(FinalOptions(run, out=str(tmp_path / "ref"), spp=128, denoise=False, **opts), log=lambda m: None)
    rgb = lambda p: np.stack([read_exr(p)[c] for c in "RGB"], -1)  # noqa: E731
    a, n, r = (
        rgb(os.path.join(d, "view0", f)) for d, f in ((dn, "0000.exr"), (dn, "0000_noisy.exr"), (ref, "0000.exr"))
    )
    lower = read_exr(os.path.join(ref, "view0", "0000.exr"))["depth"] > 0
    lower[:24] = False
    rmse = lambda img: np.sqrt(np.mean((img - r)[lower] ** 2))  # noqa: E731
    assert lower.sum() > 500 and rmse(n) >= 3 * rmse(a), (rmse(n), rmse(a))
    grad = lambda img: np.abs(np.diff(img.mean(-1), axis=1)).max()  # noqa: E731
    assert grad(a) >= 0.7 * grad(r), (grad(a), grad(r))


@pytest.mark.e2e
def test_final_render_of_a_run(tmp_path, tiny_run):
    from mi_msdi.render.final import FinalOptions, render_final

    run = tiny_run[0]
    for cam in ("default", "turntable", "follow"):
        out = render_final(
            FinalOptions(
                run, out=str(tmp_path / cam), spp=2, res=32, camera=cam, frames="0:3", count=1500, progress=False
            ),
            log=lambda m: None,
        )
        assert os.path.isfile(os.path.join(out, "view0", "0000.exr")) and os.path.isfile(
            os.path.join(out, "view0", "0002.png")
        )
    assert os.path.isfile(os.path.join(str(tmp_path / "default"), "view3", "0001.exr"))
    for cam in ("default", "turntable", "follow"):  # the human fills 40-70 % of every view at the start
        rec = json.load(open(os.path.join(str(tmp_path / cam), "cameras.json")))
        fills = [v["human_fill"] for v in rec["frames"][0]["views"]]
        assert len(rec["frames"]) == 3 and all(0.4 <= f <= 0.7 for f in fills), (cam, fills)
        assert (rec["frames"][0]["views"][0]["width"], rec["frames"][0]["views"][0]["height"]) == (32, 18)
    _check_denoising(_standing_still(run, str(tmp_path / "still")), tmp_path)
    # an HDR environment map instead of the sky: a bright warm map makes the frame warmer
    env = np.ones((16, 32, 3), np.float32) * np.array([3.0, 1.5, 0.5], np.float32)
    write_exr(str(tmp_path / "env.exr"), env)
    warm = render_final(
        FinalOptions(
            run,
            out=str(tmp_path / "env"),
            spp=4,
            res=24,
            frames="0:1",
            count=500,
            progress=False,
            env=str(tmp_path / "env.exr"),
            denoise=False,
        ),
        log=lambda m: None,
    )
    w = read_exr(os.path.join(warm, "view0", "0000.exr"))
    assert w["R"].mean() > 1.5 * w["B"].mean()
    with pytest.raises(FileNotFoundError, match="--env"):
        render_final(FinalOptions(run, out=str(tmp_path / "x"), env=str(tmp_path / "none.exr"), progress=False))
    for v in range(4):  # every default view is lit and no emitter is in sight
        d = read_exr(os.path.join(str(tmp_path / "default"), f"view{v}", "0000.exr"))
        lum = np.stack([d[c] for c in "RGB"], -1) @ np.array([0.2126, 0.7152, 0.0722])
        assert lum.mean() >= 0.1 and lum.max() < 2.0, (v, lum.mean(), lum.max())
    # every second frame: the video plays at 20 / 2 fps, so it lasts as long as the motion; the
    # index (moov) comes before the data (mdat) so that browsers stream it
    out = render_final(
        FinalOptions(
            run, out=str(tmp_path / "step"), spp=1, res=16, camera="default", frames="0:8:2", count=500, progress=False
        ),
        log=lambda m: None,
    )
    import imageio.v2 as iio2

    video = os.path.join(out, "default_view0.mp4")
    reader = iio2.get_reader(video, format="FFMPEG")
    assert reader.get_meta_data()["fps"] == pytest.approx(10.0) and reader.count_frames() == 4
    data = open(video, "rb").read()
    assert data.index(b"moov") < data.index(b"mdat")
    out = render_final(
        FinalOptions(
            run,
            out=str(tmp_path / "spectral"),
            spp=2,
            res=32,
            camera="follow",
            frames="0:1",
            count=1500,
            spectral=True,
            progress=False,
        ),
        log=lambda m: None,
    )
    assert os.path.isfile(os.path.join(out, "view0", "0000.exr"))
    import mitsuba as mi

    assert mi.variant() == "llvm_ad_rgb"  # switched back


@pytest.mark.e2e
@pytest.mark.parametrize("name", ["quickstart", "scene_xml", "ablation"])
def test_notebooks_execute(name, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("MI_MSDI_NOTEBOOK_FAST", "1")
    book = nbformat.read(os.path.join(ROOT, "notebooks", f"{name}.ipynb"), as_version=4)
    client = nbclient.NotebookClient(book, timeout=600, kernel_name="python3", resources={"metadata": {"path": ROOT}})
    client.execute()
    errors = [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", []) if o.output_type == "error"]
    assert not errors


def test_spectral_final_render_matches_rgb(variant):
    """The same lit scene in llvm_ad_spectral: finite, shadowed, and close to the RGB render."""
    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins

    def scene_dict(spectral):
        blob = random_cloud(1, spread=0.0, scale=(0.3, 0.3), opacity=(0.95, 0.95))
        blob.means[:] = 0
        blob.means[:, 1] = 1.5
        blob.sh[:, 0] = torch.tensor([1.2, -0.5, -1.0])  # a reddish albedo
        floor = {
            "type": "rectangle",
            "to_world": mi.ScalarTransform4f().rotate([1, 0, 0], -90).scale(3),
            "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": 0.7}},
        }
        return {
            "type": "scene",
            "floor": floor,
            "g": ellipsoids_dict(blob, spectral=spectral),
            "sun": {"type": "directional", "direction": [0, -1, 0.3], "irradiance": 3.0},
            "sensor": sensor_dict(origin=(0.0, 1.5, 3.5), target=(0, 1.0, 0), res=33, spp=64, fov=40),
        }

    rgb = np.array(mi.load_dict({"type": "gaussian_lit"}).render(mi.load_dict(scene_dict(False)), seed=0))
    mi_msdi.set_variant("llvm_ad_spectral")
    try:
        spec = np.array(mi.load_dict({"type": "gaussian_lit"}).render(mi.load_dict(scene_dict(True)), seed=0))
    finally:
        mi_msdi.set_variant("llvm_ad_rgb")
    assert np.isfinite(spec).all() and spec.shape == rgb.shape
    c = slice(12, 21)
    blob_rgb, blob_spec = rgb[c, c].reshape(-1, 3).mean(0), spec[c, c].reshape(-1, 3).mean(0)
    assert blob_spec[0] > blob_spec[2]  # still reddish
    np.testing.assert_allclose(blob_spec, blob_rgb, rtol=0.15, atol=0.02)


def test_interpolate_motion_between_frames():
    from mi_msdi.body.motion import canonical_6d, interpolate
    from mi_msdi.pipeline.demo import demo_motion

    X = demo_motion(10, 0.0).X
    np.testing.assert_allclose(interpolate(X, torch.tensor([0.0, 3.0, 9.0])), canonical_6d(X[[0, 3, 9]]), atol=1e-6)
    mid = interpolate(X, torch.tensor([2.5, -1.0, 12.0]))
    np.testing.assert_allclose(mid[0, :3], (X[2, :3] + X[3, :3]) / 2, atol=1e-6)
    np.testing.assert_allclose(mid[1:], canonical_6d(X[[0, 9]]), atol=1e-6)  # clamped to the clip


def test_motion_blur_spreads_a_moving_human(tmp_path):
    """A human sliding sideways 0.25 m per frame: with the shutter open for a whole frame the
    silhouette (the human's matte) spreads along the motion and gains partly covered pixels."""
    from mi_msdi.body.motion import Motion, save_motion
    from mi_msdi.pipeline.demo import demo_motion
    from mi_msdi.render.final import FinalOptions, render_final
    from mi_msdi.render.images import read_exr

    X = demo_motion(5, 0.0).X.clone()
    X[:, :3] = X[:1, :3]
    X[:, 0] += 0.25 * torch.arange(5.0)
    run = tmp_path / "run"
    run.mkdir()
    save_motion(Motion(X), str(run / "motion.npz"))
    alphas = {}
    for shutter in (0.0, 1.0):
        out = render_final(
            FinalOptions(
                str(run),
                out=str(tmp_path / f"s{shutter}"),
                spp=8,
                res=48,
                frames="2:3",
                count=1500,
                shutter=shutter,
                blur_samples=4,
                progress=False,
            ),
            log=lambda m: None,
        )
        alphas[shutter] = read_exr(os.path.join(out, "view0", "0002.exr"))["matte"]
    sharp, blurred = alphas[0.0], alphas[1.0]
    assert np.isfinite(blurred).all()

    # the matte is 1 on the human and 0 elsewhere: partly covered pixels are the human's edges
    partial = lambda a: ((a > 0.05) & (a < 0.95)).sum()  # noqa: E731
    assert partial(blurred) > 1.5 * partial(sharp)
    with pytest.raises(ValueError, match="shutter"):
        render_final(FinalOptions(str(run), shutter=2.0, progress=False), log=lambda m: None)


def test_contact_sheet_labels_each_tile():
    from mi_msdi.render.images import contact_sheet

    tiles = [np.full((40, 120, 3), v, np.float32) for v in (0.2, 0.5, 0.8, 0.3)]
    plain = contact_sheet(tiles, columns=2)
    labelled = contact_sheet(tiles, columns=2, labels=["view 0 | frame 0 | 0.00 s"] * 3 + ["view 1 | frame 9 | 0.45 s"])
    assert plain.shape == labelled.shape == (80, 240, 3)
    changed = np.abs(plain - labelled).max(-1) > 1e-3
    for r, q in ((0, 0), (0, 1), (1, 0), (1, 1)):  # every tile: text in its top-left corner, nothing elsewhere
        tile = changed[r * 40 : (r + 1) * 40, q * 120 : (q + 1) * 120]
        assert tile[:14, :].any() and not tile[16:, :].any()
    assert 0.95 < labelled.max() <= 1.0 + 1e-6  # white ink


def _walk(length=5.0, seed=0):
    """Points of a 1.8 m tall, 0.4 m wide body walking ``length`` m along +Z, and the body at the
    start (the subject)."""
    g = np.random.default_rng(seed)
    body = np.stack([g.uniform(-0.2, 0.2, 300), g.uniform(0, 1.8, 300), g.uniform(-0.15, 0.15, 300)], 1)
    path = np.concatenate([body + [0.0, 0.0, z] for z in np.linspace(0, length, 11)])
    return path, body


def _in_frame(cam, pts) -> float:
    """Largest |x| or |y| of the points on the image plane (1 = the frame's edge)."""
    return float(np.abs(cam.project(pts)).max())


@pytest.mark.parametrize("width,height", [(256, 144), (200, 200)])
def test_framing_keeps_every_point_in_frame_and_comes_close(width, height):
    """Each default view is as close as its points allow: every point inside the frame with the
    margin, one on its edge; a view along the walk comes closer than one across it."""
    from mi_msdi.render.cameras import framing_cameras

    pts, _ = _walk()
    cams = framing_cameras(pts, width=width, height=height, margin=1.1)
    for cam in cams:
        assert (cam.width, cam.height, cam.fov) == (width, height, 40.0)
        assert 1 / 1.1 - 1e-3 <= _in_frame(cam, pts) <= 1 / 1.1 + 1e-6
    d = [np.linalg.norm(np.subtract(cam.origin, cam.target)) for cam in cams]
    if width == height:
        assert d[0] < 0.9 * d[1]  # azimuth 0 looks along the walk (+Z), 90 across it


def test_framing_makes_the_human_fill_40_to_70_percent_at_the_start():
    """With the subject given (16:9): side views of a 5 m walk hold the human at >= 40 % of the
    frame height at 40°; the view along the walk, the human starting at its far end, takes a longer
    lens to reach 45 %; a motion in place backs off to 70 %; everything stays in frame."""
    from mi_msdi.render.cameras import ZOOM_TO, framing_cameras

    pts, start = _walk()
    cams = framing_cameras(pts, start, 256, 144)
    for cam in cams:
        assert 0.4 <= cam.fill(start) <= 0.7 and _in_frame(cam, pts) <= 1 / 1.1 + 1e-6
    assert cams[1].fov == cams[3].fov == 40.0  # across the walk: the default lens already frames it
    assert cams[0].fov < 40.0 and cams[0].fill(start) == pytest.approx(ZOOM_TO, abs=0.03)
    still, body = _walk(length=0.0)
    for cam in framing_cameras(still, body, 256, 144):
        assert cam.fill(body) == pytest.approx(0.7, abs=1e-3)  # backed off: not 1 / 1.1


def test_turntable_and_follow_cameras_frame_the_human():
    from mi_msdi.render.final import cameras_for

    pts, start = _walk()
    frames = list(range(24))
    pelvis = np.stack([np.zeros(24), np.full(24, 0.95), np.linspace(0, 5, 24)], 1)
    cams = cameras_for("turntable", pelvis, pts, start, frames, 256, 144)
    assert 0.4 <= cams[0][0].fill(start) <= 0.7
    for (cam,) in cams:  # one radius and lens, in frame all round
        assert _in_frame(cam, pts) <= 1 / 1.1 + 1e-6
        assert np.linalg.norm(np.subtract(cam.origin, cam.target)) == pytest.approx(
            np.linalg.norm(np.subtract(cams[0][0].origin, cams[0][0].target))
        )
    cams = cameras_for("follow", pelvis, pts, start, frames, 256, 144)
    assert cams[0][0].fill(start) == pytest.approx(0.55, abs=1e-3)
    for k, (cam,) in enumerate(cams):  # the body stays in frame as the camera follows the root
        assert _in_frame(cam, start + [0.0, 0.0, pelvis[k, 2]]) < 1.0


def test_aspect_and_film_size():
    from mi_msdi.render.cameras import film_size, parse_aspect

    assert parse_aspect("16:9") == pytest.approx(16 / 9) and parse_aspect("1") == 1.0
    assert film_size(256, 16 / 9) == (256, 144) and film_size(100, 1.0) == (100, 100)
    assert film_size(48, 16 / 9)[1] % 2 == 0
    for bad in ("16/9", "0:1", "a:b", "100:1", ""):
        with pytest.raises(ValueError, match="--aspect"):
            parse_aspect(bad)


def test_final_render_uses_the_runs_own_body_and_human(tmp_path, monkeypatch):
    """A run generated with --smplx/--human-ply renders with them (its config.yaml), unless the
    render options name others; an unreadable config.yaml is a one-line error."""
    from mi_msdi.body.motion import Motion, save_motion
    from mi_msdi.render import final

    run = tmp_path / "run"
    run.mkdir()
    save_motion(Motion.rest(3), str(run / "motion.npz"))
    (run / "config.yaml").write_text("instruction: walk\nsmplx: /models/SMPLX_NEUTRAL.npz\nhuman_ply: /data/me.ply\n")
    seen = []

    class Stop(Exception):
        pass

    def fake_create(source, body, count):
        seen.append((body, source))
        raise Stop

    monkeypatch.setattr(final, "load_body", lambda name: name)
    monkeypatch.setattr(final.GaussianHuman, "create", fake_create)
    for opts, want in (
        ({}, ("/models/SMPLX_NEUTRAL.npz", "/data/me.ply")),
        ({"smplx": "mannequin", "human_ply": "other.ply"}, ("mannequin", "other.ply")),
    ):
        with pytest.raises(Stop):
            final.render_final(final.FinalOptions(str(run), progress=False, **opts), log=lambda m: None)
        assert seen[-1] == want
    (run / "config.yaml").write_text("smplx: [unclosed\n")
    with pytest.raises(ValueError, match="config.yaml: not a readable YAML file"):
        final.render_final(final.FinalOptions(str(run), progress=False), log=lambda m: None)
    (run / "config.yaml").unlink()
    with pytest.raises(Stop):
        final.render_final(final.FinalOptions(str(run), progress=False), log=lambda m: None)
    assert seen[-1] == ("mannequin", "procedural")
    for bad, match in (
        ({"camera": "top"}, "--camera"),
        ({"res": 4}, "res = 4: expected an integer >= 8"),
        ({"view": "log"}, "--view"),
        ({"frames": "1:x"}, "--frames"),
        ({"blur_samples": 0}, "blur_samples = 0"),
        ({"shutter": 1.5}, "shutter = 1.5"),
    ):
        with pytest.raises(ValueError, match=match):
            final.FinalOptions(str(run), **bad)
