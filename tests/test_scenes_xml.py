import os

import numpy as np
import pytest

import mitsuba as mi
from mi_msdi.body.motion import Motion, X_from_axis_angle, save_motion

SCENES = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scenes")


@pytest.mark.parametrize("name", ["gaussian_human.xml", "human_table.xml"])
def test_scenes_load_and_render(variant, name):
    scene = mi.load_file(os.path.join(SCENES, name), spp=2, res=48, count=4000, aovs="true")
    img = np.array(mi.render(scene))
    assert img.shape == (48, 48, 5) and np.isfinite(img).all()
    alpha = img[..., 3]
    assert alpha.max() == pytest.approx(1.0, abs=0.02)
    if name == "gaussian_human.xml":
        assert alpha.min() == 0.0  # background around the Gaussian-only human
    else:
        assert img[..., :3].mean() > 0.1  # lit floor and table, not black occluders
    rgb = mi.render(mi.load_file(os.path.join(SCENES, name), spp=1, res=16, count=1000))  # the default: RGB
    assert np.array(rgb).shape == (16, 16, 3)
    params = mi.traverse(scene)
    assert "human.data" in params and "human.opacities" in params  # the XML id survives the factory


def _xml(tmp_path, body):
    path = tmp_path / "s.xml"
    path.write_text(f'<scene version="3.0.0"><shape type="gaussian_human" id="h">{body}</shape></scene>')
    return str(path)


def test_motion_and_frame_pose_the_human(variant, tmp_path):
    rng = np.random.default_rng(0)
    X = X_from_axis_angle(
        np.tile([[0.0, 1.3, 0.0]], (3, 1)) + [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
        np.zeros((3, 3)),
        np.tile(rng.normal(scale=0.3, size=(1, 63)), (3, 1)),
    )
    save_motion(Motion(X), tmp_path / "m.npz")
    centres = []
    for f in range(3):
        s = mi.load_file(
            _xml(
                tmp_path,
                f'<string name="motion" value="m.npz"/><integer name="frame" value="{f}"/>'
                f'<integer name="count" value="2000"/>',
            )
        )
        centres.append(np.array(mi.traverse(s)["h.data"]).reshape(-1, 10)[:, :3].mean(0))
    assert centres[1][0] - centres[0][0] == pytest.approx(1.0, abs=1e-3)  # the root moved 1 m in x
    assert centres[2][0] - centres[0][0] == pytest.approx(2.0, abs=1e-3)


@pytest.mark.parametrize(
    "body,message",
    [
        ('<string name="motoin" value="m.npz"/>', "unknown parameter 'motoin'; did you mean 'motion'"),
        ('<string name="gaussians" value="missing.ply"/>', "parameter 'gaussians': file 'missing.ply' not found"),
        ('<integer name="frame" value="5"/>', "parameter 'frame' = 5 is outside the motion's 1 frames"),
        ('<float name="extent" value="-1"/>', "'extent' must be > 0"),
        ('<string name="body" value="/nowhere/SMPLX_NEUTRAL.npz"/>', "SMPL-X model file not found"),
        ('<string name="motion" value="nomotion.npz"/>', "motion file not found"),
    ],
)
def test_bad_parameters_give_clear_errors(variant, tmp_path, body, message):
    with pytest.raises(Exception) as e:
        mi.load_file(_xml(tmp_path, body + '<integer name="count" value="500"/>'))
    assert message in str(e.value)
    assert "gaussian_human" in str(e.value)


def test_corrupt_ply_named_in_error(variant, tmp_path):
    (tmp_path / "bad.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nproperty float x\nend_header\n\x00\x00"
    )
    with pytest.raises(Exception) as e:
        mi.load_file(_xml(tmp_path, '<string name="gaussians" value="bad.ply"/>'))
    assert "bad.ply" in str(e.value) and "truncated" in str(e.value)


def test_bound_ply_from_xml(variant, tmp_path):
    from mi_msdi.assets.gaussians import write_ply
    from mi_msdi.assets.human import procedural_human
    from mi_msdi.body.models import MannequinBody

    cloud, _ = procedural_human(MannequinBody(), count=1500)
    write_ply(cloud, tmp_path / "human.ply")
    s = mi.load_file(_xml(tmp_path, '<string name="gaussians" value="human.ply"/>'))
    assert np.array(mi.traverse(s)["h.data"]).size == 1500 * 10
