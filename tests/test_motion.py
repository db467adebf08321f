import numpy as np
import pytest
import torch

from mi_msdi.body.motion import (
    DIM,
    Motion,
    MotionError,
    X_from_axis_angle,
    X_to_axis_angle,
    load_motion,
    resample,
    save_motion,
)


def _motion(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return Motion(
        X_from_axis_angle(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)), rng.normal(scale=0.5, size=(n, 63))),
        betas=rng.normal(size=10).astype(np.float32),
    )


def test_npz_round_trip(tmp_path):
    m = _motion()
    save_motion(m, tmp_path / "m.npz")
    z = np.load(tmp_path / "m.npz")
    assert z["trans"].shape == (12, 3) and z["pose_body"].shape == (12, 63) and str(z["up_axis"]) == "y"
    assert float(z["mocap_frame_rate"]) == float(z["mocap_framerate"]) == 20 and str(z["surface_model_type"]) == "smplx"
    assert z["poses"].shape == (12, 165) and np.array_equal(z["poses"][:, 3:66], z["pose_body"])
    assert np.all(z["poses"][:, 66:] == 0) and np.array_equal(z["poses"][:, :3], z["root_orient"])
    back = load_motion(tmp_path / "m.npz")
    torch.testing.assert_close(back.X, m.X)
    np.testing.assert_array_equal(back.betas, m.betas)


def test_axis_angle_only_file_reads(tmp_path):
    m = _motion()
    t, ro, pb = X_to_axis_angle(m.X)
    np.savez(tmp_path / "aa.npz", trans=t, root_orient=ro, pose_body=pb, mocap_frame_rate=20.0, up_axis="y")
    back = load_motion(tmp_path / "aa.npz")
    torch.testing.assert_close(back.X, m.X, atol=1e-5, rtol=0)


@pytest.mark.parametrize(
    "fields,message",
    [
        (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3))), "missing keys"),
        (
            dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 60))),
            "pose_body has shape",
        ),
        (dict(trans=np.full((5, 3), np.nan), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63))), "NaN"),
        (
            dict(
                trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63)), mocap_frame_rate=30.0
            ),
            "frame rate 30 fps, expected 20",
        ),
        (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63)), up_axis="z"), "Z-up"),
        (
            dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63)), up_axis="x"),
            "'y' or 'z'",
        ),
        (dict(trans=np.zeros((5, 3)), poses=np.zeros((5, 100))), "poses has shape"),
        # lying on its side, no up_axis, not AMASS's layout: the up axis cannot be told
        (
            dict(
                trans=np.zeros((5, 3)), root_orient=np.tile([0.0, 0.0, np.pi / 2], (5, 1)), pose_body=np.zeros((5, 63))
            ),
            "cannot tell the up axis",
        ),
    ],
)
def test_bad_motion_files(tmp_path, fields, message):
    np.savez(tmp_path / "bad.npz", **fields)
    with pytest.raises(MotionError, match=message) as e:
        load_motion(tmp_path / "bad.npz")
    assert "bad.npz" in str(e.value)


def test_not_a_file(tmp_path):
    (tmp_path / "junk.npz").write_bytes(b"junk")
    with pytest.raises(MotionError, match="not a readable"):
        load_motion(tmp_path / "junk.npz")
    with pytest.raises(MotionError, match="not found"):
        load_motion(tmp_path / "none.npz")


def test_wrong_shapes_and_nan_in_X():
    with pytest.raises(MotionError, match=f"\\(N, {DIM}\\)"):
        Motion(torch.zeros(4, 100))
    X = Motion.rest(3).X.clone()
    X[1, 5] = float("nan")
    with pytest.raises(MotionError, match="frame 1"):
        Motion(X)


def test_resample_keeps_duration_and_rotations(tmp_path):
    m = _motion(31)
    m.fps = 30.0
    r = resample(m, 20)
    assert len(r) == 21 and r.fps == 20
    torch.testing.assert_close(r.X[0], m.X[0], atol=1e-5, rtol=0)
    torch.testing.assert_close(r.X[-1], m.X[-1], atol=1e-5, rtol=0)


def _amass_file(path, body, layout, seed=0, n=10):
    """An AMASS-style Z-up file of a standing body (root turned +90 deg about X, as AMASS's are)
    and the Y-up world joints it must give: the Z-up joints turned by -90 deg about X."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    up = Rotation.from_euler("x", 90, degrees=True)
    ro = (up * Rotation.from_rotvec(rng.normal(scale=0.2, size=(n, 3)))).as_rotvec()
    trans = rng.normal(size=(n, 3)) + [0.0, 0.0, 0.9]
    pb = rng.normal(scale=0.3, size=(n, 63))
    extra = 165 - 66 if layout == "smplx" else 156 - 66
    poses = np.concatenate([ro, pb, rng.normal(scale=0.1, size=(n, extra))], 1)
    if layout == "smplx":
        np.savez(
            path,
            trans=trans,
            poses=poses,
            root_orient=ro,
            pose_body=pb,
            betas=np.zeros(16),
            mocap_frame_rate=np.array(20.0),
            surface_model_type="smplx",
            gender="neutral",
        )
    else:  # SMPL+H: poses only, the other spelling of the frame rate
        np.savez(path, trans=trans, poses=poses, betas=np.zeros(16), mocap_framerate=np.array(20.0), gender="male")
    with torch.no_grad():
        J = body.joints(
            torch.tensor(trans, dtype=torch.float32),
            torch.tensor(ro, dtype=torch.float32),
            torch.tensor(pb, dtype=torch.float32).reshape(n, 21, 3),
        )
    return Rotation.from_euler("x", -90, degrees=True).apply(J.reshape(-1, 3).numpy()).reshape(J.shape)


@pytest.mark.parametrize("layout", ["smplx", "smplh"])
@pytest.mark.parametrize("model", ["smplx", "mannequin"])
def test_amass_files_load_upright(tmp_path, smplx_file, layout, model):
    """AMASS SMPL-X and SMPL+H npz files (Z-up, no up_axis) load Y-up with the body they belong
    to: every joint where the Z-up file puts it, turned to Y-up (the rotation is about the body's
    rest pelvis, which is not at the origin); without the body, a clear error."""
    from mi_msdi.body.models import SMPLX, load_body
    from mi_msdi.body.motion import joint_positions

    body = (
        SMPLX(smplx_file) if model == "smplx" else load_body("mannequin")
    )  # (the synthetic SMPL-X is not human-shaped)
    assert body.rest_joints()[0].abs().max() > 0.01  # the pelvis offset matters
    path = tmp_path / f"{layout}.npz"
    expected = _amass_file(path, body, layout)
    with pytest.raises(MotionError, match="Z-up"):
        load_motion(path)
    m = load_motion(path, body=body)
    got = joint_positions(m.X, body).numpy()
    assert np.abs(got - expected[:, : got.shape[1]]).max() < 1e-4
    if model == "mannequin":
        head, pelvis = got[:, 15], got[:, 0]
        assert np.all(head[:, 1] > pelvis[:, 1] + 0.3)  # upright in Y
    save_motion(m, tmp_path / "ours.npz")  # ours: Y-up, read back as is
    torch.testing.assert_close(load_motion(tmp_path / "ours.npz").X, m.X)


def test_up_axis_read_off_the_data(tmp_path):
    """A file with neither up_axis nor AMASS's keys: a body standing in Y is Y-up, one standing
    in Z (root turned +90 deg about X) is Z-up and needs the body."""
    n = 5
    np.savez(tmp_path / "y.npz", trans=np.zeros((n, 3)), root_orient=np.zeros((n, 3)), pose_body=np.zeros((n, 63)))
    assert load_motion(tmp_path / "y.npz").X.shape == (n, DIM)
    np.savez(
        tmp_path / "z.npz",
        trans=np.zeros((n, 3)),
        root_orient=np.tile([np.pi / 2, 0.0, 0.0], (n, 1)),
        pose_body=np.zeros((n, 63)),
    )
    with pytest.raises(MotionError, match="Z-up"):
        load_motion(tmp_path / "z.npz")


def test_gaussian_human_poses_an_amass_file(tmp_path):
    """An AMASS-layout file at 60 fps in a scene: resampled to 20 fps (frame counts at 20 fps) and
    turned upright."""
    import mitsuba as mi

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
    from mi_msdi.body.models import load_body

    body = load_body("mannequin")
    _amass_file(tmp_path / "a.npz", body, "smplx", n=31)
    z = dict(np.load(tmp_path / "a.npz"))
    z["mocap_frame_rate"] = np.array(60.0)
    np.savez(tmp_path / "a60.npz", **z)
    shape = mi.load_dict({"type": "gaussian_human", "motion": str(tmp_path / "a60.npz"), "frame": 10, "count": 300})
    means = np.array(mi.traverse(shape)["data"]).reshape(-1, 10)[:, :3]
    assert np.ptp(means[:, 1]) > 1.0  # spread along Y: standing
    with pytest.raises(Exception, match="outside the motion's 11 frames"):  # 31 frames at 60 fps = 11 at 20
        mi.load_dict({"type": "gaussian_human", "motion": str(tmp_path / "a60.npz"), "frame": 11, "count": 300})
