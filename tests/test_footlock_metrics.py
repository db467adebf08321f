"""Foot-lock pass (two-bone IK) and the gait metrics, on synthetic motions with known answers."""

import math

import numpy as np
import pytest
import torch

from mi_msdi.body.motion import X_from_axis_angle, joint_positions
from mi_msdi.metrics import motion as M
from mi_msdi.optimise.footlock import contact_targets, foot_lock, rotation_between, solve_leg, world_rotations


def _walk(n=40, speed=0.3):
    t = torch.arange(n, dtype=torch.float64) / 20.0
    pose = torch.zeros(n, 21, 3, dtype=torch.float64)
    pose[:, 0, 0] = 0.3 * torch.sin(2 * math.pi * t)
    pose[:, 3, 0] = 0.3
    trans = torch.stack([torch.zeros(n, dtype=torch.float64), torch.full((n,), 0.9, dtype=torch.float64), speed * t], 1)
    return X_from_axis_angle(trans.numpy(), np.zeros((n, 3)), pose.reshape(n, 63).numpy())


def test_rotation_between_and_world_rotations(mannequin):
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(50, 3, generator=g), torch.randn(50, 3, generator=g)
    R = rotation_between(a, b)
    got = (R @ a[..., None])[..., 0]
    torch.testing.assert_close(
        got / got.norm(dim=-1, keepdim=True), b / b.norm(dim=-1, keepdim=True), atol=1e-5, rtol=0
    )
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3).expand(50, 3, 3), atol=1e-5, rtol=0)
    X = _walk(10).float()
    Rw = world_rotations(X)
    J = joint_positions(X, mannequin)
    rest = mannequin.rest_joints()
    # the world rotation of the hip carries the rest thigh onto the posed one
    thigh = (Rw[:, 1] @ (rest[4] - rest[1])[:, None])[..., 0]
    torch.testing.assert_close(thigh, J[:, 4] - J[:, 1], atol=1e-5, rtol=0)


def test_two_bone_ik_reaches_reachable_targets_and_keeps_lengths():
    g = torch.Generator().manual_seed(1)
    H = torch.zeros(20, 3)
    K = torch.tensor([0.0, -0.4, 0.05]).expand(20, 3)
    A = torch.tensor([0.0, -0.8, 0.0]).expand(20, 3)
    d = torch.nn.functional.normalize(torch.tensor([0.0, -1.0, 0.0]) + 0.3 * torch.randn(20, 3, generator=g), dim=-1)
    T = H + d * (0.3 + 0.45 * torch.rand(20, 1, generator=g))  # within reach (thigh + shin = 0.80 m)
    K2, A2 = solve_leg(H, K, A, T)
    torch.testing.assert_close(A2, T, atol=1e-5, rtol=0)
    torch.testing.assert_close((K2 - H).norm(dim=-1), (K - H).norm(dim=-1), atol=1e-5, rtol=0)
    torch.testing.assert_close((A2 - K2).norm(dim=-1), (A - K).norm(dim=-1), atol=1e-5, rtol=0)
    u = torch.nn.functional.normalize(T - H, dim=-1)
    pole = K - H
    side = pole - (pole * u).sum(-1, keepdim=True) * u  # the knee bends toward its old side of the leg line
    assert ((K2 - H) * side).sum(-1).min() > 0


def test_contact_targets_hold_still_and_blend():
    ankle = torch.stack([torch.linspace(0, 1, 20), torch.zeros(20), torch.zeros(20)], 1)
    c = torch.zeros(20, dtype=torch.bool)
    c[4:14] = True
    target, w = contact_targets(ankle, c, blend=3)
    assert w[:4].eq(0).all() and w[14:].eq(0).all() and w[7:11].eq(1).all() and 0 < w[4] < w[5] < 1
    torch.testing.assert_close(target[4:14], ankle[4:14].mean(0).expand(10, 3))


def test_foot_lock_pins_the_contact_foot_only(mannequin):
    X = _walk().float()
    J = joint_positions(X, mannequin)
    contact = torch.zeros(len(X), 2, dtype=torch.bool)
    contact[5:30, 0] = True
    Y = foot_lock(X, mannequin, contact)
    J2 = joint_positions(Y, mannequin)
    drift = lambda P: float((P - P.mean(0)).norm(dim=-1).max())  # noqa: E731
    assert drift(J[8:27, 7]) > 0.2 and drift(J2[8:27, 7]) < 0.015
    assert torch.equal(J2[:, 8], J[:, 8]) and torch.equal(J2[:, 0], J[:, 0])  # other leg and pelvis untouched
    torch.testing.assert_close((J2[:, 4] - J2[:, 1]).norm(dim=-1), (J[:, 4] - J[:, 1]).norm(dim=-1), atol=1e-5, rtol=0)


def test_foot_lock_puts_contact_soles_on_the_ground_under_them(mannequin):
    from mi_msdi.optimise.footlock import floor

    n = 30
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 3 * 3] = 0.6  # left knee (joint 4) bent: room to reach a lower target
    pose[:, 4 * 3] = 0.6
    pose[:, 0] = -0.3  # left hip flexed against it, so the foot stays under the body
    pose[:, 3] = -0.3
    lift = mannequin.rest_joints()[7:9, 1] - mannequin.rest_vertices()[:, 1].min()  # ankle above the sole
    X = X_from_axis_angle(np.array([[0.0, 0.9, 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    J = joint_positions(X, mannequin)
    X[:, 1] -= float((J[:, 7:9, 1] - lift).max()) + 0.06  # the ankles 6 cm or more too low: soles in the floor
    J = joint_positions(X, mannequin)
    contact = torch.ones(n, 2, dtype=torch.bool)
    Y = foot_lock(X, mannequin, contact, ground=floor)
    J2 = joint_positions(Y, mannequin)
    assert (J[10:20, 7:9, 1] - lift).abs().min() > 0.05
    assert (J2[10:20, 7:9, 1] - lift).abs().max() < 2e-3  # soles on y = 0 where fully blended in
    box = lambda xz: torch.where(xz[:, 0] > 0, 0.04, 0.0)  # noqa: E731  a 4 cm plate under +x (the left foot)
    J3 = joint_positions(foot_lock(X, mannequin, contact, ground=box), mannequin)
    left = 7 if float(J[0, 7, 0]) > 0 else 8
    other = 15 - left
    assert abs(float(J3[15, left, 1] - lift[left - 7]) - 0.04) < 2e-3
    assert abs(float(J3[15, other, 1] - lift[other - 7])) < 2e-3
    far = lambda xz: torch.full((len(xz),), -1.0)  # noqa: E731  beyond max_lift: left where it is
    torch.testing.assert_close(
        joint_positions(foot_lock(X, mannequin, contact, ground=far), mannequin)[15, 7:9],
        joint_positions(foot_lock(X, mannequin, contact), mannequin)[15, 7:9],
    )


def test_foot_lock_lifts_swing_feet_out_of_a_support(mannequin):
    """Feet without contact are raised where their sole would be inside the surface under them
    (a foot swinging over a step's edge) and left alone elsewhere."""
    X = _walk().float()
    J = joint_positions(X, mannequin)
    lift = mannequin.rest_joints()[7:9, 1] - mannequin.rest_vertices()[:, 1].min()
    z_edge = float(J[:, 0, 2].median())
    top = float((J[:, 7:9, 1] - lift).max()) + 0.05  # a plate 5 cm above every sole
    step = lambda xz: torch.where(xz[:, 1] > z_edge, top, 0.0).to(xz.dtype)  # noqa: E731
    J2 = joint_positions(foot_lock(X, mannequin, torch.zeros(len(X), 2, dtype=torch.bool), ground=step), mannequin)
    for a in (7, 8):
        over = J2[:, a, 2] > z_edge
        assert over.any() and (~over).any()
        assert float((J2[over, a, 1] - lift[a - 7]).min()) > top - 2e-3  # soles on or above the plate
        toe_over = J2[:, a + 3, 2] > z_edge  # toes over the plate: the foot is lifted and flat, toes out of it
        toe_rest = float(mannequin.rest_joints()[a + 3, 1] - mannequin.rest_vertices()[:, 1].min())
        assert float((J2[toe_over, a + 3, 1] - toe_rest).min()) > top - 0.01
        before = J[:, a, 2] <= z_edge
        keep = before & ~over & (J[:, a + 3, 2] <= z_edge) & (J[:, a, 1] - lift[a - 7] >= 0)
        torch.testing.assert_close(J2[keep, a], J[keep, a], atol=1e-4, rtol=0)  # off the plate: untouched


# -- metrics ----------------------------------------------------------------------------------------


def _feet_track(n, left, right, pelvis_speed=1.0, toe_height=0.0):
    """Joints (n,22,3) with chosen ankle/toe tracks; hips face +Z; pelvis moves along +Z."""
    J = np.zeros((n, 22, 3))
    J[:, 0, 2] = pelvis_speed * np.arange(n) / 20.0
    J[:, 0, 1] = 0.9
    J[:, 1], J[:, 2] = J[:, 0] + [0.1, -0.1, 0], J[:, 0] + [-0.1, -0.1, 0]
    J[:, 16], J[:, 17] = J[:, 0] + [0.2, 0.5, 0], J[:, 0] + [-0.2, 0.5, 0]
    J[:, 7], J[:, 8] = left, right
    J[:, 10], J[:, 11] = left + [0, toe_height, 0.1], right + [0, toe_height, 0.1]
    return J


def test_gait_figures_on_an_ideal_walk():
    """Steps of 0.7 m at 2 steps/s: each foot rests 0.5 s then swings 0.5 s."""
    n, fps = 80, 20
    t = np.arange(n) / fps

    def foot(phase):
        z = np.zeros(n)
        for k in range(n):
            cycle = (t[k] + phase) % 1.0
            step = np.floor(t[k] + phase)
            z[k] = 1.4 * step + (0 if cycle < 0.5 else 1.4 * (cycle - 0.5) * 2)
        return np.stack([np.zeros(n), np.full(n, 0.08), z - 0.7 * phase * 2], 1)

    J = _feet_track(n, foot(0.0), foot(0.5), pelvis_speed=1.4)
    g = M.gait(J)
    assert g["planted"] > 0.9 and g["steps_per_s"] == pytest.approx(2.0, abs=0.3)
    assert g["median_speed"] == pytest.approx(1.4, abs=0.01) and g["frozen_legs"] == 0
    # the same pelvis with both feet dragged along: nothing planted, legs frozen
    drag = np.stack([np.zeros(n), np.full(n, 0.08), 1.4 * t], 1)
    g2 = M.gait(_feet_track(n, drag, drag, pelvis_speed=1.4))
    assert g2["planted"] == 0.0 and g2["frozen_legs"] == 1


def test_skating_ratio_as_omnicontrol_defines_it():
    n = 40
    still = np.tile([0.1, 0.0, 0.0], (n, 1))
    slide = np.stack([np.full(n, -0.1), np.zeros(n), 0.03 * np.arange(n)], 1)  # 3 cm a frame on the ground
    assert M.skating_ratio(_feet_track(n, still, still), rest_toe_height=0.0) == 0.0
    assert M.skating_ratio(_feet_track(n, still, slide), rest_toe_height=0.0) > 0.85
    slow = slide * [1, 1, 0.5]  # 1.5 cm a frame: under the 2.5 cm threshold
    assert M.skating_ratio(_feet_track(n, still, slow), rest_toe_height=0.0) == 0.0
    lifted = slide + [0, 0.1, 0]  # sliding 10 cm above the ground is a swing, not a skate
    assert M.skating_ratio(_feet_track(n, still, lifted), rest_toe_height=0.0) == 0.0


def test_heading_error():
    n = 10
    J = _feet_track(n, np.zeros((n, 3)), np.zeros((n, 3)))
    assert M.heading_error(J, np.zeros(n)) == pytest.approx(0.0, abs=1e-6)
    assert M.heading_error(J, np.full(n, math.radians(30))) == pytest.approx(30.0, abs=1e-4)
    assert M.heading_error(J, np.full(n, math.pi)) == pytest.approx(180.0, abs=1e-4)


def test_plan_ground_is_the_top_the_plan_stands_on_and_the_floor_elsewhere():
    from types import SimpleNamespace

    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.stages.feet import plan_ground

    box = procedural_object("box", position=(1.0, 0.0, 2.0), count=100)
    table = procedural_object("table", position=(-2.0, 0.0, 0.0), count=100)
    box.name, table.name = "box", "table"
    traj = SimpleNamespace(plan=SimpleNamespace(contacts=[SimpleNamespace(kind="feet_on_top", object="box")]))
    ground = plan_ground(traj, [box, table])
    h = ground(torch.tensor([[1.0, 2.0], [-2.0, 0.0], [5.0, 5.0]]))
    assert h[0] == pytest.approx(box.support_height(), abs=1e-6) and h[0] > 0.1
    assert h[1] == 0 and h[2] == 0  # the table is not stood on; open floor


def test_foot_lock_on_the_ground_flattens_pointed_feet(mannequin):
    n = 30
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 6 * 3] = pose[:, 7 * 3] = 0.7  # ankles (joints 7, 8) pitched: toes pointing down
    X = X_from_axis_angle(np.array([[0.0, 0.9, 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    rest = mannequin.rest_joints()
    drop_rest = float(rest[7, 1] - rest[10, 1])  # the ankle's height above the toe joint when flat
    J = joint_positions(X, mannequin)
    assert float(J[15, 7, 1] - J[15, 10, 1]) > drop_rest + 0.04
    contact = torch.ones(n, 2, dtype=torch.bool)
    J2 = joint_positions(
        foot_lock(
            X,
            mannequin,
            contact,
            ground=lambda xz: torch.full(
                (len(xz),), float(J[0, 7, 1]) - float(rest[7, 1] - mannequin.rest_vertices()[:, 1].min())
            ),
        ),
        mannequin,
    )
    assert abs(float(J2[15, 7, 1] - J2[15, 10, 1]) - drop_rest) < 5e-3  # flat
    assert abs(float(J2[15, 8, 1] - J2[15, 11, 1]) - float(rest[8, 1] - rest[11, 1])) < 5e-3
    J3 = joint_positions(foot_lock(X, mannequin, contact), mannequin)  # no ground: the foot keeps its pitch
    torch.testing.assert_close(J3[15, 7] - J3[15, 10], J[15, 7] - J[15, 10], atol=1e-5, rtol=0)


def test_foot_lock_keeps_a_planted_foot_from_swivelling(mannequin):
    """A contact foot whose ankle turns about the vertical (toes sweeping 1-2 cm a frame about the
    ankle) is pinned *and* held at the run's mean heading on the ground: its toes stand still."""
    from mi_msdi.optimise.footlock import floor

    n = 30
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 6 * 3 + 1] = torch.linspace(-0.5, 0.5, n, dtype=torch.float64)  # left ankle (7) yaws 57 degrees
    X = X_from_axis_angle(np.array([[0.0, mannequin.floor_offset(), 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    J = joint_positions(X, mannequin)
    sweep = (J[1:, 10, [0, 2]] - J[:-1, 10, [0, 2]]).norm(dim=-1)
    assert sweep.min() > 0.003  # the toes do swivel before
    contact = torch.zeros(n, 2, dtype=torch.bool)
    contact[:, 0] = True
    J2 = joint_positions(foot_lock(X, mannequin, contact, ground=floor), mannequin)
    still = (J2[1:, [7, 10]][..., [0, 2]] - J2[:-1, [7, 10]][..., [0, 2]]).norm(dim=-1)
    assert still.max() < 2e-4, float(still.max())
    mean_dir = (J[:, 10, [0, 2]] - J[:, 7, [0, 2]]).mean(0)  # pointing the way it points on average
    got = J2[0, 10, [0, 2]] - J2[0, 7, [0, 2]]
    assert torch.nn.functional.cosine_similarity(got, mean_dir, dim=0) > 0.999


def _lowest_foot_vertex(X, body):
    """The lowest posed vertex of each frame (N,) (the feet's soles here)."""
    from mi_msdi.metrics.evaluate import body_inputs

    return body.posed_points(*body_inputs(X), torch.arange(len(body.rest_vertices())))[..., 1].min(1).values


def test_feet_put_flat_on_a_surface_lose_their_roll_not_only_their_pitch(mannequin):
    """Ankles rolled 35 degrees about the foot's long axis (one edge of each sole down): the foot
    lock on the floor and standing on a top level the whole sole, so that no edge of it goes into
    the surface (a rolled foot's joints can be at their flat heights while its edge is 3 cm under)."""
    from mi_msdi.optimise.footlock import floor, standing_legs

    n = 12
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 6 * 3 + 2] = -0.6  # left ankle (7) rolled about its forward axis, the outer edge down
    pose[:, 7 * 3 + 2] = 0.6  # right ankle (8), mirrored
    X = X_from_axis_angle(np.array([[0.0, mannequin.floor_offset(), 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    assert float(_lowest_foot_vertex(X, mannequin).max()) < -0.01  # an edge of a sole under the floor
    Y = foot_lock(X, mannequin, torch.ones(n, 2, dtype=torch.bool), ground=floor)
    assert float(_lowest_foot_vertex(Y, mannequin).min()) > -3e-3
    top = 0.0  # the same on a top the legs stand on
    Z = standing_legs(X, mannequin, torch.ones(n), torch.full((n,), top))
    assert float(_lowest_foot_vertex(Z, mannequin).min()) > top - 3e-3
    Y0 = foot_lock(X, mannequin, torch.ones(n, 2, dtype=torch.bool))  # no ground: the foot keeps its roll
    torch.testing.assert_close(_lowest_foot_vertex(Y0, mannequin), _lowest_foot_vertex(X, mannequin), atol=2e-3, rtol=0)


def test_foot_lock_flattens_swing_feet_whose_toes_point_into_the_ground(mannequin):
    """No contact, ankles above the floor, toes pitched down through it: the feet are flattened
    (toes out of the floor), feet whose toes clear the floor keep their pitch."""
    from mi_msdi.optimise.footlock import floor

    n = 10
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 6 * 3] = pose[:, 7 * 3] = 0.9  # toes pointing down
    rest = mannequin.rest_joints()
    sole = float(mannequin.rest_vertices()[:, 1].min())
    X = X_from_axis_angle(np.array([[0.0, 0.9, 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    J = joint_positions(X, mannequin)
    lift = float(rest[7, 1]) - sole
    X[:, 1] -= float(J[0, 7, 1]) - lift - 0.01  # ankles' soles 1 cm above the floor, toes below it
    J = joint_positions(X, mannequin)
    toe_rest = float(rest[10, 1]) - sole
    assert float(J[:, [10, 11], 1].max()) < toe_rest - 0.02
    none = torch.zeros(n, 2, dtype=torch.bool)
    J2 = joint_positions(foot_lock(X, mannequin, none, ground=floor), mannequin)
    assert float(J2[:, [10, 11], 1].min()) > toe_rest - 0.01
    high = X.clone()
    high[:, 1] += 0.3  # the same feet 30 cm up: nothing to do
    torch.testing.assert_close(foot_lock(high, mannequin, none, ground=floor), high)


def test_contact_at_the_ends_of_the_motion_is_held_fully():
    ankle = torch.stack([torch.linspace(0, 1, 20), torch.zeros(20), torch.zeros(20)], 1)
    c = torch.zeros(20, dtype=torch.bool)
    c[:6] = True
    c[12:] = True
    _, w = contact_targets(ankle, c, blend=3)
    assert w[0] == 1 and w[-1] == 1 and w[5] < 1 and w[12] < 1  # ramps only at lift-off and landing


def test_standing_legs_put_hovering_feet_under_the_hips_on_the_top(mannequin):
    from mi_msdi.optimise.footlock import standing_legs

    n = 10
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 0] = pose[:, 3] = 0.9  # hips extended backwards, knees bent: feet trailing behind
    pose[:, 9] = pose[:, 12] = 1.2
    X = X_from_axis_angle(np.array([[0.0, 1.2, 0.0]] * n), np.zeros((n, 3)), pose.numpy()).float()
    J = joint_positions(X, mannequin)
    lift = mannequin.rest_joints()[7:9, 1] - mannequin.rest_vertices()[:, 1].min()
    top = float(J[0, 0, 1]) - 0.8  # a top the straight legs can just reach
    w = torch.linspace(0, 1, n)
    J2 = joint_positions(standing_legs(X, mannequin, w, torch.full((n,), top)), mannequin)
    assert (J2[-1, 7:9, 1] - lift - top).abs().max() < 5e-3  # soles on the top
    assert (J2[-1, 7:9, [0, 2]] - J2[-1, 1:3, [0, 2]]).norm(dim=-1).max() < 5e-3  # under the hips
    torch.testing.assert_close(J2[0], J[0])  # weight 0: untouched
    torch.testing.assert_close((J2[:, 4] - J2[:, 1]).norm(dim=-1), (J[:, 4] - J[:, 1]).norm(dim=-1), atol=1e-5, rtol=0)


def test_standing_legs_at_a_place_keep_the_feet_planted_while_the_pelvis_settles(mannequin):
    """A body still travelling 15 cm forward after it landed: feet placed where the hips come to
    rest stay there in every frame (under the hips frame by frame they slid with the pelvis)."""
    from mi_msdi.optimise.footlock import standing_legs

    n = 10
    trans = np.array([[0.0, 1.0, 0.15 * i / (n - 1)] for i in range(n)])
    X = X_from_axis_angle(trans, np.zeros((n, 3)), np.zeros((n, 63))).float()
    J = joint_positions(X, mannequin)
    lift = mannequin.rest_joints()[7:9, 1] - mannequin.rest_vertices()[:, 1].min()
    top = float((J[0, 7:9, 1] - lift).min()) + 0.02
    place = J[-1, 1:3][:, [0, 2]]
    J2 = joint_positions(standing_legs(X, mannequin, torch.ones(n), torch.full((n,), top), place=place), mannequin)
    assert (J2[:, 7:9][..., [0, 2]] - place).norm(dim=-1).max() < 5e-3  # planted at the place
    assert (J2[:, 7:9, 1] - lift - top).abs().max() < 5e-3  # on the top
    slid = joint_positions(standing_legs(X, mannequin, torch.ones(n), torch.full((n,), top)), mannequin)
    assert float((slid[-1, 7, [0, 2]] - slid[0, 7, [0, 2]]).norm()) > 0.1  # without a place: under the moving hips


def test_standing_legs_lower_a_body_whose_legs_cannot_reach(mannequin):
    from mi_msdi.optimise.footlock import standing_legs

    n = 4
    X = X_from_axis_angle(np.array([[0.0, 1.2, 0.0]] * n), np.zeros((n, 3)), np.zeros((n, 63))).float()
    J = joint_positions(X, mannequin)
    lift = mannequin.rest_joints()[7:9, 1] - mannequin.rest_vertices()[:, 1].min()
    top = float((J[0, 7:9, 1] - lift).min()) - 0.1  # 10 cm below where straight legs end
    J2 = joint_positions(standing_legs(X, mannequin, torch.ones(n), torch.full((n,), top)), mannequin)
    assert (J2[:, 7:9, 1] - lift - top).abs().max() < 5e-3
    assert float(J[0, 0, 1] - J2[0, 0, 1]) == pytest.approx(0.1, abs=0.01)  # lowered by the shortfall


def test_body_penetration_sees_every_vertex_of_every_frame(mannequin):
    """A body standing on a 0.5-m box, its soles 3 cm into the top in one (odd) frame of five:
    the object penetration is that depth, the floor's none."""
    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.metrics.evaluate import body_penetration

    box = procedural_object("box", count=100)
    y = np.full(5, mannequin.floor_offset() + 0.5)
    y[3] -= 0.03
    X = X_from_axis_angle(np.stack([np.zeros(5), y, np.zeros(5)], 1), np.zeros((5, 3)), np.zeros((5, 63))).float()
    assert body_penetration(X, mannequin, [box], points=3000, every=2)["object_penetration_max"] < 2e-3  # what it was
    far = procedural_object("table", position=(3.0, 0.0, 0.0), count=100)
    far.name = "far table"
    got = body_penetration(X, mannequin, [box, far])
    assert got["object_penetration_max"] == pytest.approx(0.03, abs=3e-3)
    assert got["floor_penetration_max"] == 0.0
    # per object: the box's depth in one frame of five, the table untouched
    assert got["object_penetration"]["box"]["max"] == pytest.approx(0.03, abs=3e-3)
    assert got["object_penetration"]["box"]["frames_over_2cm"] == pytest.approx(0.2)
    assert got["object_penetration"]["far table"] == {"max": 0.0, "frames_over_2cm": 0.0}
    X[3, 1] += 0.03
    assert body_penetration(X, mannequin, [box])["object_penetration_max"] < 2e-3


def test_the_seated_body_is_measured_on_its_own_surface(mannequin):
    """The body seated upright (hips and knees at 90 degrees) on the chair with its pelvis joint at
    the seat plus its seated offset, then h higher: what rests on the seat (pelvis and thighs) is h
    above it, the pelvis's own skin its fixed height above the thighs' more, the joint the offset
    plus h; below the seat the surface reads negative (through it)."""
    from types import SimpleNamespace

    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.metrics.evaluate import contact_figures
    from mi_msdi.planning.plan import Contact

    chair = procedural_object("chair", count=100)
    seat, offset = chair.support_height(), mannequin.seat_offset()
    traj = SimpleNamespace(plan=SimpleNamespace(contacts=[Contact("pelvis_on_seat", 1.0, "chair")], stand_up=False))
    lo, hi = chair.aabb
    pose = np.zeros((1, 63))
    pose[0, [0, 3]] = -math.pi / 2  # hips flexed
    pose[0, [9, 12]] = math.pi / 2  # knees
    centre = (lo + hi) / 2 - mannequin.rest_joints()[0].numpy()
    got = {}
    for h in (0.0, 0.06, -0.05):
        y = seat + offset + h - float(mannequin.rest_joints()[0, 1])
        X = X_from_axis_angle(np.array([[centre[0], y, centre[2]]]), np.zeros((1, 3)), pose).float()
        got[h] = contact_figures(X, mannequin, traj, [chair])
        assert got[h]["seated_surface_above_seat"] == pytest.approx(h, abs=1e-3)
        assert got[h]["pelvis_above_seat"] == pytest.approx(offset + h, abs=1e-3)
        assert got[h]["seat_gap"] == pytest.approx(h, abs=1e-3)
    lift = got[0.0]["pelvis_surface_above_seat"]
    assert 0.0 < lift < 0.06  # the buttocks' skin above the thighs'
    assert got[0.06]["pelvis_surface_above_seat"] == pytest.approx(lift + 0.06, abs=1e-3)
    assert not contact_figures(X, mannequin, SimpleNamespace(plan=SimpleNamespace(contacts=[])), [chair])
    up = X.repeat(3, 1)  # seated, then a stand-up's last two frames 0.4 m higher: read at the seated one
    up[1:, 1] += 0.4
    rising = SimpleNamespace(
        plan=SimpleNamespace(contacts=traj.plan.contacts, stand_up=True),
        pelvis=np.array([[0, 0.6, 0], [0, 0.9, 0], [0, 1.0, 0]]),
    )
    assert contact_figures(up, mannequin, rising, [chair])["seat_gap"] == pytest.approx(-0.05, abs=1e-3)


def test_a_free_foot_whose_toes_point_into_the_floor_is_levelled_where_allowed(mannequin):
    """Ankle and toe joints above their flat heights, toes pitched down so that the toe tips are
    under the floor: the final pass lifts them out in the frames ``only`` allows and leaves the
    others as they were."""
    from mi_msdi.optimise.footlock import floor, sole_depth

    n = 8
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 9 * 3] = pose[:, 10 * 3] = 1.0  # the toes (joints 10, 11) bent down 57 degrees
    X = X_from_axis_angle(
        np.array([[0.0, mannequin.floor_offset() + 0.01, 0.0]] * n), np.zeros((n, 3)), pose.numpy()
    ).float()
    J = joint_positions(X, mannequin)
    rest = mannequin.rest_joints()
    assert float(J[0, 10, 1]) > float(rest[10, 1] + mannequin.floor_offset())  # the toe joint is above its flat height
    assert float(sole_depth(X, mannequin, 7, floor).min()) > 0.005  # its tips are under the floor
    only = torch.zeros(n, 2, dtype=torch.bool)
    only[2:6] = True
    Y = foot_lock(X, mannequin, torch.zeros(n, 2, dtype=torch.bool), ground=floor, only=only)
    for a in (7, 8):
        d = sole_depth(Y, mannequin, a, floor)
        assert float(d[2:6].max()) < 2e-3
    torch.testing.assert_close(Y[[0, 7]], X[[0, 7]], atol=1e-5, rtol=0)  # two frames from the allowed ones: untouched


def test_object_depth_is_exact_near_the_edges_of_a_mesh():
    """Against the box's own geometry (0.5 m cube on the floor at the origin): a point just above
    the top near its edge is outside, points inside read their distance to the nearest face."""
    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.metrics.evaluate import object_depth

    box = procedural_object("box", count=100)
    pts = np.array([[0.0, 0.51, 0.249], [0.0, 0.45, 0.24], [0.1, 0.25, 0.0], [0.0, 0.3, 0.3]])
    d = object_depth(box, pts)
    assert d[0] < 0 and d[3] < 0
    np.testing.assert_allclose(d[1:3], [0.01, 0.15], atol=1e-6)


def test_upright_torso_stands_a_bent_body_up_with_its_arms_hanging(mannequin):
    """Pelvis pitched 40 degrees forward and the spine bent another 60, arms hanging: weight 1
    stands the torso up (pelvis level, facing kept; head above the pelvis), the upper arms keep
    their world orientation, the pelvis stays where it is; weight 0 changes nothing."""
    from mi_msdi.optimise.footlock import upright_torso

    n = 3
    pose = torch.zeros(n, 63, dtype=torch.float64)
    pose[:, 2 * 3] = pose[:, 5 * 3] = pose[:, 8 * 3] = 0.35  # spine1-3 bent forward (about +X)
    root = np.array([[0.7, 0.0, 0.0], [0.7, 0.0, 0.0], [0.7, 0.0, 0.0]])
    X = X_from_axis_angle(np.array([[0.0, 1.0, 0.0]] * n), root, pose.numpy()).float()
    # turn the whole body to face 30 degrees left, bent as it is
    from mi_msdi.body.rotations import matrix_to_6d, rotation_6d_to_matrix, rotation_about_y

    turn = rotation_about_y(torch.full((n,), 0.5))
    X[:, 3:9] = matrix_to_6d(turn @ rotation_6d_to_matrix(X[:, 3:9]))
    w = torch.tensor([0.0, 0.5, 1.0])
    Y = upright_torso(X, w)
    torch.testing.assert_close(Y[0], X[0], atol=1e-5, rtol=0)
    R, R2 = world_rotations(X), world_rotations(Y)
    J, J2 = joint_positions(X, mannequin), joint_positions(Y, mannequin)
    torch.testing.assert_close(J2[:, 0], J[:, 0], atol=1e-5, rtol=0)  # the pelvis stays
    assert abs(float(R2[2, 0][1, 1]) - 1.0) < 1e-5  # the pelvis's up axis vertical
    fwd = R2[2, 0][:, 2]
    assert abs(math.atan2(float(fwd[0]), float(fwd[2])) - 0.5) < 1e-4  # facing kept
    head = J2[2, 15] - J2[2, 0]
    assert float(head[[0, 2]].norm()) < 0.02 and float(head[1]) > 0.4  # the head straight above the pelvis
    assert float((J[2, 15] - J[2, 0])[[0, 2]].norm()) > 0.3  # it was far forward
    torch.testing.assert_close(R2[:, [16, 17]], R[:, [16, 17]], atol=1e-5, rtol=0)  # the arms hang as they hung
    assert 0.1 < float((J2[1, 15] - J2[1, 0])[[0, 2]].norm()) < float((J[1, 15] - J[1, 0])[[0, 2]].norm())  # half-way


def test_heading_figures_see_a_turn_on_the_spot_that_overshoots_and_a_flick():
    from mi_msdi.body.models import MannequinBody

    rest = MannequinBody().rest_joints()[:22].double().numpy()
    yaw = np.radians(np.r_[np.linspace(0, 120, 30), np.full(9, 120.0), [150.0], np.full(10, 120.0)])  # 90 planned
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.stack(
        [np.stack([c, 0 * c, s], -1), np.stack([0 * c, 1 + 0 * c, 0 * c], -1), np.stack([-s, 0 * c, c], -1)], 1
    )
    J = np.einsum("nij,kj->nki", R, rest - rest[0])  # turning on the spot about the pelvis
    plan = np.radians(np.r_[np.linspace(0, 90, 30), np.full(20, 90.0)])
    f = M.heading_figures(J, plan)
    assert f["heading_error_end_deg"] == pytest.approx(30.0, abs=0.5)  # ends 30 degrees past the plan
    assert f["heading_error_p95_deg"] == pytest.approx(30.0, abs=1.0) and f["heading_error_all_deg"] > 10
    assert f["hip_yaw_step_max_deg"] == pytest.approx(30.0, abs=1e-6)  # the one-frame flick to 150 and back
    assert M.heading_figures(J, yaw)["heading_error_end_deg"] == pytest.approx(
        0.0, abs=0.5
    )  # the rest pose faces +Z to 0.2 degrees
    assert M.heading_error(J, plan, np.zeros(len(J))) != M.heading_error(
        J, plan, np.zeros(len(J))
    )  # no moving frame: nan


def test_plan_figures_tell_a_backwards_walk_a_slow_one_a_turn_a_sit_and_a_jump():
    from mi_msdi.body.models import MannequinBody

    rest = MannequinBody().rest_joints()[:22].double().numpy()
    n, fps = 60, 20.0

    def body(yaw, root):  # the rest pose turned by yaw (N,) about its pelvis, pelvis at root (N,3)
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.stack(
            [np.stack([c, 0 * c, s], -1), np.stack([0 * c, 1 + 0 * c, 0 * c], -1), np.stack([-s, 0 * c, c], -1)], 1
        )
        return np.einsum("nij,kj->nki", R, rest - rest[0]) + root[:, None]

    z = np.arange(n) * 0.7 / fps  # 0.7 m/s along +Z
    path = np.stack([0 * z, np.full(n, rest[0, 1]), z], 1)
    forward = M.plan_figures(body(np.zeros(n), path), path, np.zeros(n), fps)
    back = M.plan_figures(body(np.full(n, np.pi), path), path, np.zeros(n), fps)  # faces -Z while going +Z
    assert forward["cruise_speed_done"] == pytest.approx(0.7, abs=1e-6) == forward["cruise_speed_planned"]
    assert forward["backward_share_done"] == 0.0 and back["backward_share_done"] == 1.0
    assert back["backward_share_planned"] == 0.0  # ... which the plan (facing +Z) did not ask for
    still = np.repeat(path[:1], n, 0)
    turn = np.radians(np.linspace(0, 135, n))
    f = M.plan_figures(body(turn, still), still, np.radians(np.linspace(0, 90, n)), fps)
    k = 1 - 4 / (n - 1)  # last five frames against the first five
    assert f["turn_done_deg"] == pytest.approx(135 * k, abs=0.5) and f["turn_planned_deg"] == pytest.approx(
        90 * k, abs=1e-6
    )
    low = still - np.linspace(0, 0.4, n)[:, None] * [0, 1, 0]  # the whole body sinks 0.4 m: a pelvis drop
    f = M.plan_figures(body(np.zeros(n), low), still, np.zeros(n), fps)
    assert f["pelvis_drop"] == pytest.approx(0.4 - 0.4 * 2 / (n - 1), abs=1e-6)  # from its first 5 frames' mean
    assert f["pelvis_low_s"] == pytest.approx(5 / fps) and f["pelvis_rise_end"] == pytest.approx(0.4 * 2 / (n - 1))
    seat = low.copy()
    seat[40:, 1] = low[39, 1]  # ... held seated for the last second
    assert M.plan_figures(body(np.zeros(n), seat), still, np.zeros(n), fps)["pelvis_low_s"] == pytest.approx(25 / fps)
    up = still + (np.abs(np.arange(n) - 30) < 5)[:, None] * [0, 0.12, 0]  # both feet 12 cm up for 9 frames
    assert M.plan_figures(body(np.zeros(n), up), still, np.zeros(n), fps)["lower_foot_up_max"] == pytest.approx(0.12)


def test_each_stage_of_a_plan_is_measured_on_its_own_frames(mannequin):
    """metrics.json's plan_stages: the figures of each stage over its own frames. A body that
    follows the plan of "walk to the chair and sit on it" exactly walks at the planned speed in the
    walk stage and drops its pelvis onto the seat in the sit stage (and not before)."""
    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.body.rotations import axis_angle_to_6d
    from mi_msdi.metrics.evaluate import motion_metrics
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription
    from mi_msdi.planning.refine import refine

    chair = procedural_object("chair", position=(0.0, 0.0, 3.0), count=100)
    scene = SceneDescription.of_body("walk to the chair and sit on it", [ObjectInfo.from_object(chair)], mannequin)
    traj = refine(make_plan(scene), scene)
    assert len(traj.stages) == 2
    n = traj.frames
    transl = torch.as_tensor(traj.pelvis, dtype=torch.float32) - mannequin.rest_joints()[0]
    orient = axis_angle_to_6d(
        torch.stack([torch.zeros(n), torch.as_tensor(traj.heading, dtype=torch.float32), torch.zeros(n)], 1)
    )
    X = torch.cat([transl, orient, axis_angle_to_6d(torch.zeros(n, 21, 3)).reshape(n, -1)], 1)
    m = motion_metrics(X, mannequin, traj)
    walk, sit = m["plan_stages"]
    assert (walk["first_frame"], sit["first_frame"]) == (0, traj.stages[1][0]) and sit["last_frame"] == n - 1
    assert walk["prompt"] == traj.stages[0][1] and sit["prompt"] == traj.stages[1][1]
    assert walk["cruise_speed_done"] == pytest.approx(walk["cruise_speed_planned"], rel=0.05)
    assert walk["pelvis_drop"] < 0.05 < 0.25 < sit["pelvis_drop"]
    assert sit["pelvis_low_s"] >= 1.0  # the plan's seated hold
