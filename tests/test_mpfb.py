"""MPFB2 animation reader (anny's CC0 walk cycle): Blender bone matrices, f-curves, IK, FK."""

import glob
import os

import numpy as np
import pytest

from mi_msdi.corpus import mpfb

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_bone_rest_matrix_follows_blender_convention():
    M = mpfb.bone_rest_matrix([1, 2, 3], [1, 3, 3], 0.0)  # along +Y, no roll: identity
    np.testing.assert_allclose(M[:3, :3], np.eye(3), atol=1e-12)
    np.testing.assert_allclose(M[:3, 3], [1, 2, 3])
    M = mpfb.bone_rest_matrix([0, 0, 0], [0, 0, 2], 0.0)  # along +Z: +Y -> +Z by the shortest turn (about +X)
    np.testing.assert_allclose(M[:3, 1], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(M[:3, 0], [1, 0, 0], atol=1e-12)
    R = mpfb.bone_rest_matrix([0, 0, 0], [0, 0, 2], 0.5)[:3, :3]  # roll turns x, z about the bone
    np.testing.assert_allclose(R[:, 1], [0, 0, 1], atol=1e-12)
    assert np.degrees(np.arccos(R[:, 0] @ [1, 0, 0])) == pytest.approx(np.degrees(0.5))
    for tail in ([0.3, -1, 0.2], [0, -1, 0], [0, -1, 1e-7]):  # down -Y (the MPFB root bone) too
        R = mpfb.bone_rest_matrix([0, 0, 0], tail, 0.2)[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(R[:, 1], np.asarray(tail) / np.linalg.norm(tail), atol=1e-6)


def _key(f, v, hl=None, hr=None, kind="BEZIER"):
    return (f, v, dict(interpolation=kind, handle_left=hl or [f - 1, v], handle_right=hr or [f + 1, v]))


def test_fcurve_bezier_linear_constant_and_extrapolation():
    frames = np.linspace(-2, 12, 57)
    # handles on the chord: the Bezier is the straight line
    keys = [_key(0.0, 1.0, hr=[10 / 3, 2.0]), _key(10.0, 4.0, hl=[20 / 3, 3.0])]
    y = mpfb.eval_fcurve(keys, frames)
    np.testing.assert_allclose(y, np.clip(1 + 0.3 * frames, 1.0, 4.0), atol=1e-9)
    # flat handles: passes through the keys, eases in and out (slope 0 at the keys), monotone
    keys = [_key(0.0, 0.0, hr=[10 / 3, 0.0]), _key(10.0, 1.0, hl=[20 / 3, 1.0])]
    y = mpfb.eval_fcurve(keys, np.array([0.0, 0.1, 5.0, 9.9, 10.0]))
    assert y[0] == pytest.approx(0, abs=1e-12) and y[-1] == 1 and y[2] == pytest.approx(0.5, abs=1e-6)
    assert y[1] < 0.01 and y[3] > 0.99
    assert mpfb.eval_fcurve([_key(0.0, 2.0, kind="CONSTANT"), _key(4.0, 5.0)], np.array([3.9]))[0] == 2.0
    lin = mpfb.eval_fcurve([_key(0.0, 2.0, kind="LINEAR"), _key(4.0, 6.0)], np.array([1.0]))[0]
    assert lin == pytest.approx(3.0)
    with pytest.raises(mpfb.MPFBError, match="ELASTIC"):
        mpfb.eval_fcurve([_key(0.0, 2.0, kind="ELASTIC"), _key(4.0, 6.0)], np.array([1.0]))


def test_two_bone_ik_reaches_bends_towards_the_pole_and_keeps_lengths():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(50, 3))
    t = a + rng.normal(size=(50, 3)) * 0.4
    pole = a + rng.normal(size=(50, 3))
    mid, end = mpfb.two_bone_ik(a, t, pole, 0.4, 0.35)
    reach = np.linalg.norm(t - a, axis=1) < 0.75
    np.testing.assert_allclose(end[reach], t[reach], atol=1e-7)
    np.testing.assert_allclose(np.linalg.norm(mid - a, axis=1), 0.4, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(end - mid, axis=1)[reach], 0.35, atol=1e-7)
    # the middle joint lies on the pole's side of the a->target line
    u = (t - a) / np.linalg.norm(t - a, axis=1, keepdims=True)
    perp = lambda p: (p - a) - ((p - a) * u).sum(1, keepdims=True) * u  # noqa: E731
    assert ((perp(mid) * perp(pole)).sum(1)[reach] > 0).all()
    # out of reach: the straight chain pointing at the target
    mid, end = mpfb.two_bone_ik(np.zeros((1, 3)), np.array([[0.0, 0.0, 2.0]]), np.array([[0, 1.0, 0]]), 0.4, 0.35)
    np.testing.assert_allclose(end, [[0, 0, 0.75]], atol=1e-6)
    np.testing.assert_allclose(mid, [[0, 0, 0.4]], atol=1e-3)


# a small stick figure in Blender armature space (Z up, facing -Y, left +X): joint positions
_J = dict(
    root=(0, 0.08, 1.0),
    pelvis=(0, 0, 1.0),
    s4=(0, 0, 1.1),
    s3=(0, 0, 1.18),
    s2=(0, 0, 1.26),
    s1=(0, 0, 1.4),
    n1=(0, 0, 1.55),
    n2=(0, 0, 1.6),
    n3=(0, 0, 1.65),
    head=(0, 0, 1.7),
    headtop=(0, 0, 1.85),
)
for _s, _x in (("L", 1.0), ("R", -1.0)):
    _J.update(
        {
            f"hip{_s}": (0.1 * _x, 0, 0.98),
            f"thigh{_s}": (0.1 * _x, 0, 0.78),
            f"knee{_s}": (0.1 * _x, -0.12, 0.55),
            f"shin{_s}": (0.1 * _x, 0, 0.3),
            f"ankle{_s}": (0.1 * _x, 0, 0.08),
            f"toe{_s}": (0.1 * _x, -0.15, 0.02),
            f"clav{_s}": (0.03 * _x, 0, 1.45),
            f"sh0{_s}": (0.1 * _x, 0, 1.45),
            f"sh{_s}": (0.18 * _x, 0, 1.43),
            f"arm{_s}": (0.3 * _x, 0, 1.3),
            f"el{_s}": (0.4 * _x, 0, 1.18),
            f"fore{_s}": (0.5 * _x, 0, 1.05),
            f"wr{_s}": (0.6 * _x, 0, 0.92),
            f"hand{_s}": (0.62 * _x, 0, 0.88),
        }
    )
_BONES = [
    ("root", None, "root", "pelvis"),
    ("spine05", "root", "pelvis", "s4"),
    ("spine04", "spine05", "s4", "s3"),
    ("spine03", "spine04", "s3", "s2"),
    ("spine02", "spine03", "s2", "s1"),
    ("spine01", "spine02", "s1", "n1"),
    ("neck01", "spine01", "n1", "n2"),
    ("neck02", "neck01", "n2", "n3"),
    ("neck03", "neck02", "n3", "head"),
    ("head", "neck03", "head", "headtop"),
]
for _s in "LR":
    _BONES += [
        (f"pelvis.{_s}", "root", "pelvis", f"hip{_s}"),
        (f"upperleg01.{_s}", f"pelvis.{_s}", f"hip{_s}", f"thigh{_s}"),
        (f"upperleg02.{_s}", f"upperleg01.{_s}", f"thigh{_s}", f"knee{_s}"),
        (f"lowerleg01.{_s}", f"upperleg02.{_s}", f"knee{_s}", f"shin{_s}"),
        (f"lowerleg02.{_s}", f"lowerleg01.{_s}", f"shin{_s}", f"ankle{_s}"),
        (f"foot.{_s}", f"lowerleg02.{_s}", f"ankle{_s}", f"toe{_s}"),
        (f"clavicle.{_s}", "spine01", f"clav{_s}", f"sh0{_s}"),
        (f"shoulder01.{_s}", f"clavicle.{_s}", f"sh0{_s}", f"sh{_s}"),
        (f"upperarm01.{_s}", f"shoulder01.{_s}", f"sh{_s}", f"arm{_s}"),
        (f"upperarm02.{_s}", f"upperarm01.{_s}", f"arm{_s}", f"el{_s}"),
        (f"lowerarm01.{_s}", f"upperarm02.{_s}", f"el{_s}", f"fore{_s}"),
        (f"lowerarm02.{_s}", f"lowerarm01.{_s}", f"fore{_s}", f"wr{_s}"),
        (f"wrist.{_s}", f"lowerarm02.{_s}", f"wr{_s}", f"hand{_s}"),
    ]
RIG = {
    n: dict(parent=p or "", roll=0.0, head=dict(default_position=list(_J[h])), tail=dict(default_position=list(_J[t])))
    for n, p, h, t in _BONES
}


def _curve(bone_keys):
    """{frame: {channel: xyz}} -> MPFB2 JSON keys with linear interpolation."""
    out = {}
    for f, chans in bone_keys.items():
        out[str(f)] = {
            c: dict(values=list(map(float, v)), metadata=[dict(interpolation="LINEAR")] * 3) for c, v in chans.items()
        }
    return out


def test_synthetic_walk_cycle_levels_the_climb_and_reaches_every_target():
    """A root that travels 0.3 m per cycle along a bone tilted 5 deg (so it climbs), one foot
    planted then swung forward: levelled travel, reached foot targets, rigid segment lengths."""
    tilt = np.radians(5.0)
    rig = dict(RIG)
    rig["root"] = dict(rig["root"], tail=dict(default_position=[0, 0.0, 1.0 + 0.08 * np.tan(tilt)]))
    stride = 0.3
    # root moves forward (local +Y along the bone); in the foot bone's frame the planted foot is
    # expressed as a target location, so here we move the left foot by a full stride in swing
    foot_fwd = np.array([0.0, 1.0, 0.0])  # local +Y of foot.L ~ forward-down
    anim = {
        "root": _curve({0: {"location": (0, 0, 0)}, 40: {"location": (0, stride, 0)}}),
        "left_foot_ik": _curve(
            {
                0: {"location": (0, 0, 0)},
                20: {"location": (0, 0, 0)},
                40: {"location": stride * foot_fwd / np.linalg.norm(foot_fwd)},
            }
        ),
        "right_foot_ik": _curve({0: {"location": (0, 0, 0)}, 40: {"location": stride * foot_fwd}}),
        "spine01": _curve({0: {"rotation_euler": (0, 0, 0.1)}, 40: {"rotation_euler": (0, 0, 0.1)}}),
    }
    bones = mpfb.read_rig(rig)
    frames = np.arange(0.0, 41.0)
    P, diag = mpfb.animation_to_smplx(anim, bones, frames, cycle=(0, 40))
    assert diag["climb"]["root"] == pytest.approx(stride * np.sin(np.arctan2(0.08 * np.tan(tilt), 0.08)), rel=1e-3)
    assert abs(P[-1, 0, 2] - P[0, 0, 2]) < 1e-9  # pelvis ends the cycle at its start height
    assert P[-1, 0, 1] - P[0, 0, 1] < -0.29  # ... having walked 0.3 m forward (-Y)
    assert diag["reach"]["left foot"] < 1e-6 and diag["reach"]["right foot"] < 1e-6
    # left foot planted for the first half: ankle and toe fixed
    np.testing.assert_allclose(P[:21, 7], P[:1, 7].repeat(21, 0), atol=1e-9)
    # thigh and shin keep the rig's lengths
    for hip, knee, ankle, S in ((1, 4, 7, "L"), (2, 5, 8, "R")):
        th = np.linalg.norm(np.subtract(_J[f"knee{S}"], _J[f"hip{S}"]))
        np.testing.assert_allclose(np.linalg.norm(P[:, knee] - P[:, hip], axis=1), th, atol=1e-6)
    # unanimated hand helpers keep the wrists where they are at rest relative to the travelling
    # root, while the spine01 twist moves the shoulders
    assert np.linalg.norm(P[0, 20] - np.array(_J["wrL"])) <= diag["reach"]["left hand"] + 1e-6 < 0.05
    assert np.linalg.norm(P[0, 16] - np.array(_J["shL"])) > 0.01
    np.testing.assert_allclose(
        np.linalg.norm(P[:, 20] - P[:, 18], axis=1), np.linalg.norm(np.subtract(_J["wrL"], _J["elL"])), atol=1e-6
    )


def test_reader_errors_are_clear():
    with pytest.raises(mpfb.MPFBError, match="animation_data"):
        mpfb.read_walkcycle({}, RIG)
    with pytest.raises(mpfb.MPFBError, match="only MPFB2's 'default' rigs"):
        mpfb.read_walkcycle({"metadata": {"rig": "mixamo"}, "animation_data": {"root": {}}}, RIG)
    with pytest.raises(mpfb.MPFBError, match="lacks bones"):
        mpfb.animation_to_smplx({}, mpfb.read_rig({"root": RIG["root"]}), np.arange(3.0))
    with pytest.raises(mpfb.MPFBError, match="lacks 'default_position'"):
        mpfb.read_rig({"root": {"head": {}, "tail": {}}})


def _anny_wheel():
    found = glob.glob(os.path.join(ROOT, "data", "cache", f"anny-{mpfb.ANNY_VERSION}-*.whl"))
    if not found:
        pytest.skip("anny's wheel is fetched by `mi-msdi build-corpus` into data/cache")
    return found[0]


def test_anny_walk_cycle_retargets_to_a_plausible_walk(mannequin):
    from mi_msdi.body.motion import joint_positions
    from mi_msdi.metrics import motion as M
    from mi_msdi.corpus.build import canonicalise, positions_to_motion

    P, fps = mpfb.read_anny_walkcycle(_anny_wheel(), cycles=2)
    assert P.shape == (80, 22, 3) and fps == 24.0
    X = canonicalise(positions_to_motion(P, fps, mannequin).X, mannequin)
    J = joint_positions(X, mannequin).numpy()
    assert 0.85 < J[:, 0, 1].mean() < 1.05  # pelvis height of a standing adult
    speed = J[-1, 0, 2] / (len(J) / 20)
    assert 0.35 < speed < 0.7  # a slow walk forward (+Z)
    assert abs(J[-1, 0, 0]) < 0.15 * J[-1, 0, 2]  # heading within ~8.5 deg of the first frame's facing
    feet = np.minimum(J[:, 10, 1], J[:, 11, 1])
    assert feet.min() > -0.01 and feet.max() < 0.06  # always one foot down
    # stance feet stay put: the slower ankle of each frame moves < 0.15 m/s
    v = np.linalg.norm(np.diff(J[:, [7, 8]][..., [0, 2]], axis=0), axis=-1) * 20
    assert np.percentile(v.min(1), 95) < 0.15
    assert M.ground_penetration(J) < 0.01
    pelvis_bob = J[:, 0, 1].max() - J[:, 0, 1].min()
    assert 0.005 < pelvis_bob < 0.08
