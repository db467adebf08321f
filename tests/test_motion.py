import numpy as np
import pytest
import torch

from mi_msdi.body.motion import (DIM, Motion, MotionError, X_from_axis_angle, X_to_axis_angle, load_motion,
                                 resample, save_motion)


def _motion(n=12, seed=0):
    rng = np.random.default_rng(seed)
    return Motion(X_from_axis_angle(rng.normal(size=(n, 3)), rng.normal(size=(n, 3)),
                                    rng.normal(scale=0.5, size=(n, 63))), betas=rng.normal(size=10).astype(np.float32))


def test_npz_round_trip(tmp_path):
    m = _motion()
    save_motion(m, tmp_path / "m.npz")
    z = np.load(tmp_path / "m.npz")
    assert z["trans"].shape == (12, 3) and z["pose_body"].shape == (12, 63) and str(z["up_axis"]) == "y"
    assert float(z["mocap_frame_rate"]) == 20
    back = load_motion(tmp_path / "m.npz")
    torch.testing.assert_close(back.X, m.X)
    np.testing.assert_array_equal(back.betas, m.betas)


def test_axis_angle_only_file_reads(tmp_path):
    m = _motion()
    t, ro, pb = X_to_axis_angle(m.X)
    np.savez(tmp_path / "amass.npz", trans=t, root_orient=ro, pose_body=pb, mocap_frame_rate=20.0)
    back = load_motion(tmp_path / "amass.npz")
    torch.testing.assert_close(back.X, m.X, atol=1e-5, rtol=0)


@pytest.mark.parametrize("fields,message", [
    (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3))), "missing keys"),
    (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 60))), "pose_body has shape"),
    (dict(trans=np.full((5, 3), np.nan), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63))), "NaN"),
    (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63)), mocap_frame_rate=30.0),
     "frame rate 30 fps, expected 20"),
    (dict(trans=np.zeros((5, 3)), root_orient=np.zeros((5, 3)), pose_body=np.zeros((5, 63)), up_axis="z"), "Z-up"),
])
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
