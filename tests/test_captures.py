"""The real captures of the corpus beyond walking (mi_msdi.corpus.captures): CMU trials from the
shared folder, holosoma's box climbs, whole sit-downs and stand-ups, activity labels, and the
per-activity evaluation's figures."""

import io
import os
import zipfile

import numpy as np
import pytest
import torch

from mi_msdi.body.models import MannequinBody
from mi_msdi.body.motion import joint_positions
from mi_msdi.corpus import captures as C
from mi_msdi.metrics.motion import frechet_distance, pose_figures

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CMU = os.path.join(ROOT, C.CMU_SHARED)


def _sitting_motion(body, drop=0.45, fps=20):
    """Stand 2 s, sit down over 1 s (pelvis down, hips and knees bent 90 degrees), sit 3 s, stand up
    over 1 s, stand 2 s: X (180,135)."""
    from mi_msdi.body.motion import Motion
    from mi_msdi.body.rotations import axis_angle_to_6d

    n = 9 * fps
    s = np.concatenate(
        [np.zeros(2 * fps), np.linspace(0, 1, fps), np.ones(3 * fps), np.linspace(1, 0, fps), np.zeros(2 * fps)]
    )
    X = Motion.rest(n, transl=(0, body.floor_offset(), 0)).X.clone()
    X[:, 1] -= torch.tensor(s * drop, dtype=X.dtype)
    for j, sign in ((1, -1), (2, -1), (4, 1), (5, 1)):  # hips flex forward, knees back
        aa = torch.zeros(n, 3)
        aa[:, 0] = torch.tensor(sign * s * np.pi / 2, dtype=torch.float32)
        X[:, 9 + (j - 1) * 6 : 9 + j * 6] = axis_angle_to_6d(aa)
    return X


def test_sit_actions_cut_whole_sit_downs_and_stand_ups():
    body = MannequinBody()
    X = _sitting_motion(body)
    acts = C.sit_actions(X, body)
    kinds = [k for _, _, k, _ in acts]
    assert kinds == ["sit", "stand", "sitstand"], acts
    J = joint_positions(X, body).numpy()
    for a, b, kind, seat in acts:
        assert b - a >= 40
        drop = J[a, 0, 1] - J[b - 1, 0, 1]
        if kind == "sit":  # from standing to held seated: ends low, the knees bent
            assert drop > 0.3 and C.knee_flexion(J[b - 1 : b]).mean() > 60
            assert (J[b - 20 : b, 0, 1] < J[a, 0, 1] - 0.3).all()  # still seated for its last second
        elif kind == "stand":
            assert drop < -0.3
        else:
            assert abs(drop) < 0.05 and J[a:b, 0, 1].min() < J[a, 0, 1] - 0.3
        assert abs(seat - float(np.median(J[60:120, 0, 1]))) < 0.05
    assert C.sit_actions(_sitting_motion(body, drop=0.0), body) == []  # standing still: no sit


def test_sit_texts_say_a_high_stool_and_activity_labels():
    assert "chair" in " ".join(C.sit_texts("sit", 0.55)) and "high stool" in C.sit_texts("sit", 0.85)[0]
    assert C.activity_of(["a person sits down on a chair"]) == "sit"
    assert C.activity_of(["a person sits down and stands up again"]) == "sit"
    assert C.activity_of(["a person stands up"]) == "stand"
    assert C.activity_of(["a person climbs onto a box"]) == "climb"
    assert C.activity_of(["a person jumps forward"]) == "jump"
    assert C.activity_of(["a person walks and turns left"]) == "turn"
    assert C.activity_of(["a person runs forward"]) == "run"
    assert C.activity_of(["a person walks forward slowly"]) == "walk"
    assert C.activity_of(["a person stands still"]) == "other"


def test_cmu_captions_come_from_the_description_of_short_trials():
    assert C.cmu_captions({"desc": "forward jump"}, 3.0)[0] == "a person jumps forward"
    assert "turns left" in C.cmu_captions({"desc": "walk, 90-degree left turn"}, 4.0)[0]
    assert C.cmu_captions({"desc": "forward jump"}, 20.0) == []  # long: described per segment
    assert C.cmu_captions({"desc": "something new"}, 3.0) == []


def _holosoma_wheel(tmp_path, T=12):
    """A wheel with one climb take in holosoma's layout (53 joints, Z up): the pelvis rises 0.5 m."""
    a = np.zeros((T, len(C.HOLOSOMA_JOINTS), 3), np.float32)
    idx = {n: i for i, n in enumerate(C.HOLOSOMA_JOINTS)}
    for name, (x, y, z) in {
        "Hips": (0, 0, 0.95),
        "LeftUpLeg": (0.1, 0, 0.9),
        "RightUpLeg": (-0.1, 0, 0.9),
        "LeftFoot": (0.1, 0, 0.1),
        "RightFoot": (-0.1, 0, 0.1),
        "Head": (0, 0, 1.6),
    }.items():
        a[:, idx[name]] = (x, y, z)
    a[:, :, 2] += np.linspace(0, 0.5, T)[:, None]
    buf = io.BytesIO()
    np.save(buf, a)
    path = tmp_path / C.HOLOSOMA_WHEEL
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(
            "holosoma_retargeting/demo_data/climb/mocap_climb_seq_9/mocap_climb_seq_9_joint_positions_f0-12.npy",
            buf.getvalue(),
        )
        z.writestr("holosoma_retargeting/demo_data/OMOMO_new/sub1.pt", b"not read")
    return str(path)


def test_holosoma_takes_are_read_y_up_with_the_smplx_joints(tmp_path):
    ((name, P, fps),) = C.read_holosoma_climbs(_holosoma_wheel(tmp_path))
    assert name == "mocap_climb_seq_9" and fps == 120.0 and P.shape == (12, 22, 3)
    assert np.allclose(P[0, 0], (0, 0.95, 0)) and np.allclose(P[-1, 0, 1], 1.45)  # Z up -> Y up, height kept
    assert np.allclose(P[0, 1], (0.1, 0.9, 0)) and np.allclose(P[0, 15], (0, 1.6, 0))  # left hip at +x, head above
    with pytest.raises(C.CaptureError, match="no demo_data/climb"):
        empty = tmp_path / "empty.whl"
        zipfile.ZipFile(empty, "w").close()
        C.read_holosoma_climbs(str(empty))


@pytest.mark.skipif(not os.path.isdir(CMU), reason="the shared CMU captures (../shared/data/cmu) are not here")
def test_shared_cmu_trials_read_on_the_floor_with_their_sit_and_jump():
    from mi_msdi.corpus.build import airborne_frames, positions_to_motion

    body = MannequinBody()
    items = {c["trial"]: c for c in C.cmu_manifest(CMU)}
    assert len(items) == 68
    P, fps = C.read_cmu_trial(CMU, items["14_31"])  # sit on stepstool, stand up
    assert fps == pytest.approx(120.0, rel=1e-4) and P.shape[1:] == (22, 3)
    X = positions_to_motion(P, fps, body).X
    kinds = [k for _, _, k, _ in C.sit_actions(X, body)]
    assert kinds.count("sit") == 2 and kinds.count("stand") == 2
    P, fps = C.read_cmu_trial(CMU, items["16_05"])  # forward jump
    assert airborne_frames(positions_to_motion(P, fps, body).X, body) >= 3


def test_cmu_manifest_errors_name_the_file(tmp_path):
    with pytest.raises(C.CaptureError, match="manifest.json: not found"):
        C.cmu_manifest(str(tmp_path))
    (tmp_path / "manifest.json").write_text('[{"file": 1}]')
    with pytest.raises(C.CaptureError, match="expected a list of trials"):
        C.cmu_manifest(str(tmp_path))


def test_pose_figures_of_a_standing_body_and_a_turn():
    from mi_msdi.body.motion import Motion
    from mi_msdi.body.rotations import axis_angle_to_6d

    body = MannequinBody()
    X = Motion.rest(20, transl=(0, body.floor_offset(), 0)).X.clone()
    f = pose_figures(joint_positions(X, body))
    assert f["twist_p95"] < 5 and f["hip_yaw_step_max"] < 1e-3  # the rest pose: shoulders 2.9 degrees off the hips
    aa = torch.zeros(20, 3)
    aa[:, 1] = torch.linspace(0, np.pi / 2, 20)  # a quarter turn over 20 frames: 4.7 degrees per frame
    X[:, 3:9] = axis_angle_to_6d(aa)
    assert pose_figures(joint_positions(X, body))["hip_yaw_step_max"] == pytest.approx(90 / 19, abs=0.05)


def test_frechet_distance_is_zero_for_one_distribution_and_grows_with_a_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4000, 3))
    b = rng.normal(size=(4000, 3))
    assert frechet_distance(a, b) < 0.02
    assert frechet_distance(a, a + [2.0, 0, 0]) == pytest.approx(4.0, abs=1e-6)  # the mean term alone
    # twice the spread: tr(S + 4S - 2 (4 S^2)^1/2) = tr(S), about 3 for unit variances
    assert frechet_distance(a, a * 2) == pytest.approx(np.trace(np.cov(a, rowvar=False)), rel=1e-3)


# the Bandai-Namco skeleton (joint names and hierarchy as in its BVH files), offsets in cm, world-aligned
_BANDAI = [
    ("Hips", None, (0, 93, 0)),
    ("Spine", "Hips", (0, 15, 0)),
    ("Chest", "Spine", (0, 9, 0)),
    ("Neck", "Chest", (0, 16, 0)),
    ("Head", "Neck", (0, 7, 0)),
    ("Shoulder_L", "Chest", (5, 13, 0)),
    ("UpperArm_L", "Shoulder_L", (10, 0, 0)),
    ("LowerArm_L", "UpperArm_L", (0, -25, 0)),
    ("Hand_L", "LowerArm_L", (0, -22, 0)),
    ("Shoulder_R", "Chest", (-5, 13, 0)),
    ("UpperArm_R", "Shoulder_R", (-10, 0, 0)),
    ("LowerArm_R", "UpperArm_R", (0, -25, 0)),
    ("Hand_R", "LowerArm_R", (0, -22, 0)),
    ("UpperLeg_L", "Hips", (9, -6, 0)),
    ("LowerLeg_L", "UpperLeg_L", (0, -39, 0)),
    ("Foot_L", "LowerLeg_L", (0, -41, 0)),
    ("Toes_L", "Foot_L", (0, -5, 12)),
    ("UpperLeg_R", "Hips", (-9, -6, 0)),
    ("LowerLeg_R", "UpperLeg_R", (0, -39, 0)),
    ("Foot_R", "LowerLeg_R", (0, -41, 0)),
    ("Toes_R", "Foot_R", (0, -5, 12)),
]


def _bandai_bvh(frames=60, speed_cm=4.0):
    """A Bandai-Namco-style BVH text (6 channels per joint, ZXY rotations, 30 fps): the rest pose
    gliding along +Z at ``speed_cm`` per frame."""
    kids = {}
    for name, parent, _ in _BANDAI:
        kids.setdefault(parent, []).append(name)
    off = {n: o for n, _, o in _BANDAI}
    lines = ["HIERARCHY"]

    def emit(name, depth, root=False):
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {name}")
        lines.append(pad + "{")
        lines.append(f"{pad}\tOFFSET {' '.join(str(float(v)) for v in off[name])}")
        lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        for k in kids.get(name, []):
            emit(k, depth + 1)
        if name not in kids:
            lines.extend([f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET 0.0 0.0 0.0", pad + "\t}"])
        lines.append(pad + "}")

    emit("Hips", 0, root=True)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333"]
    order = []

    def walk(name):
        order.append(name)
        for k in kids.get(name, []):
            walk(k)

    walk("Hips")
    for f in range(frames):
        vals = []
        for name in order:
            x, y, z = off[name]
            if name == "Hips":
                z += speed_cm * f
            vals += [x, y, z, 0.0, 0.0, 0.0]
        lines.append(" ".join(f"{v:g}" for v in vals))
    return "\n".join(lines) + "\n"


def test_bandai_takes_pick_contents_and_styles_and_read_in_metres(tmp_path):
    data = tmp_path / "dataset" / "Bandai-Namco-Research-Motiondataset-2" / "data"
    data.mkdir(parents=True)
    text = _bandai_bvh()
    for n in (
        "dataset-2_walk_normal_001",
        "dataset-2_walk_normal_002",
        "dataset-2_walk_normal_003",
        "dataset-2_walk-turn-left_active_004",
        "dataset-2_wave-left-hand_normal_001",  # a gesture: left out
        "dataset-1_run_not-confident_002",
        "dataset-2_walk_unknownstyle_001",
    ):
        (data / f"{n}.bvh").write_text(text)
    takes = C.bandai_takes(str(tmp_path), per_style=2)
    assert [t["name"] for t in takes] == [
        "dataset-1_run_not-confident_002",
        "dataset-2_walk_normal_001",
        "dataset-2_walk_normal_002",
        "dataset-2_walk-turn-left_active_004",
    ]
    by = {t["name"]: t for t in takes}
    assert by["dataset-2_walk_normal_001"]["labels"] == C.BANDAI_CONTENTS["walk"]  # "normal": no manner said
    assert by["dataset-2_walk-turn-left_active_004"]["labels"][-1] == "a person walks and turns left energetically"
    assert by["dataset-1_run_not-confident_002"]["labels"][-1] == "a person runs forward timidly"
    P, fps = C.read_bandai_take(takes[0])
    assert P.shape == (60, 22, 3) and fps == pytest.approx(30.0, rel=1e-4)
    assert np.allclose(P[0, 0], (0, 0.93, 0)) and np.allclose(P[-1, 0, 2] - P[0, 0, 2], 59 * 0.04)  # cm -> m
    assert P[0, 1, 0] > 0 > P[0, 2, 0] and P[0, 15, 1] > P[0, 12, 1] > P[0, 0, 1]  # left hip at +x, head on top
    assert np.allclose(P[0, 13], (0.10, 1.30, 0)) and np.allclose(
        P[0, 16], (0.15, 1.30, 0)
    )  # collar: Shoulder_L and UpperArm_L averaged
    (data / "dataset-2_walk_normal_001.bvh").write_text("HIERARCHY\nROOT Hips\n{\n")
    with pytest.raises(C.CaptureError, match="dataset-2_walk_normal_001.bvh: not a readable Bandai-Namco BVH"):
        C.read_bandai_take(by["dataset-2_walk_normal_001"])
    with pytest.raises(C.CaptureError, match="not a folder; give --bandai-dir"):
        C.bandai_takes(str(tmp_path / "nowhere"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(C.CaptureError, match="no Bandai-Namco BVH files"):
        C.bandai_takes(str(tmp_path / "empty"))


def test_arm_captions_say_the_carriage_and_bent_arms_replace_a_described_walk():
    from mi_msdi.corpus.build import arm_captions
    from mi_msdi.body.motion import Motion
    from mi_msdi.body.rotations import axis_angle_to_6d

    body = MannequinBody()
    X = Motion.rest(30, transl=(0, body.floor_offset(), 0)).X.clone()
    bent = X.clone()
    for j in (18, 19):  # elbows bent 100 degrees
        aa = torch.zeros(30, 3)
        aa[:, 1] = (1 if j == 18 else -1) * np.radians(100)
        bent[:, 9 + (j - 1) * 6 : 9 + j * 6] = axis_angle_to_6d(aa)
    labels = ["a person walks forward"]
    assert arm_captions(labels, bent, body) == labels + ["a person walks forward with the arms bent in front"]
    assert arm_captions(labels, bent, body, replace_bent=True) == ["a person walks forward with the arms bent in front"]
    carriage = arm_captions(labels, X, body, replace_bent=True)  # the rest pose: arms at the sides, both kept
    assert carriage in (labels, labels + ["a person walks forward with the arms at the sides"])


def test_build_corpus_names_a_bad_capture_folder_before_any_work(tmp_path, capsys):
    from mi_msdi.cli import main

    out = tmp_path / "corpus.npz"
    assert main(["build-corpus", "--out", str(out), "--cmu-dir", "", "--bandai-dir", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err.strip()
    assert "nowhere: not a folder; give --bandai-dir" in err and len(err.splitlines()) == 1
    assert main(["build-corpus", "--out", str(out), "--cmu-dir", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "manifest.json: not found" in err and "--cmu-dir ''" in err and len(err.splitlines()) == 1
    assert not out.exists()
