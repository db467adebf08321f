"""Feet held in contact while sampling (mi_msdi.prior.contact): the projection's exact behaviour."""

import math

import numpy as np
import pytest
import torch

from mi_msdi.body import features as hml
from mi_msdi.body.motion import joint_positions
from mi_msdi.body.rotations import rotation_about_y
from mi_msdi.prior.contact import (
    FootHold,
    clean_contacts,
    hold_feet,
    hold_runs,
    split_long_runs,
    swing_phase,
    widen_gaps,
)


def reference_hold_runs(P, contact):
    """Loop oracle: every maximal run of contact frames of each joint replaced by its mean."""
    P, contact = P.numpy().copy(), contact.numpy()
    out = P.copy()
    B, N, K, _ = P.shape
    for b in range(B):
        for k in range(K):
            t = 0
            while t < N:
                if contact[b, t, k]:
                    s = t
                    while t < N and contact[b, t, k]:
                        t += 1
                    out[b, s:t, k] = P[b, s:t, k].mean(0)
                else:
                    t += 1
    return out


def test_hold_runs_matches_a_loop_oracle():
    g = torch.Generator().manual_seed(0)
    P = torch.randn(3, 37, 4, 2, generator=g, dtype=torch.float64)
    contact = torch.rand(3, 37, 4, generator=g) < 0.6
    contact[0, :, 0] = True  # one run over the whole window
    contact[1, :, 1] = False  # none
    np.testing.assert_allclose(hold_runs(P, contact).numpy(), reference_hold_runs(P, contact), atol=1e-12)


def _flags(text):
    return torch.tensor([ch == "1" for ch in text])[None, :, None]  # (1,N,1)


def test_clean_contacts_fills_short_gaps_and_drops_short_runs():
    got = clean_contacts(_flags("1110011111000100000011"), 1)[0, :, 0]
    want = _flags("1111111111000000000011")[0, :, 0]  # gap of 2 filled, lone frame dropped, edge run kept
    assert torch.equal(got, want)
    assert torch.equal(clean_contacts(_flags("0101"), 0), _flags("0101"))


def test_swing_and_blend_between_holds_are_exact():
    """Between two holds 10 frames apart the foot follows the minimum-jerk path from the one mean
    to the next; past a run with no next hold in reach, the correction fades out linearly."""
    N = 30
    c = _flags("1" * 5 + "0" * 9 + "1" * 5 + "0" * 11)
    P = torch.linspace(0, 3, N, dtype=torch.float64)[None, :, None, None].expand(1, N, 1, 2).clone()
    tau = swing_phase(c, 12)[0, :, 0]
    assert torch.equal(tau[:5], torch.zeros(5)) and torch.allclose(tau[5:14], torch.arange(1, 10) / 10.0)
    assert tau[19:].abs().max() == 0  # no hold after the last run: no swing
    out = hold_runs(P, c, blend=3, swing=12)[0, :, 0, 0]
    a, b = P[0, :5, 0, 0].mean(), P[0, 14:19, 0, 0].mean()
    s = tau[5:14].double()
    torch.testing.assert_close(
        out[5:14], a + (b - a) * s**3 * (10 - 15 * s + 6 * s**2), atol=1e-6, rtol=0
    )  # tau: float32
    torch.testing.assert_close(out[14:19], b.expand(5))
    d = b - P[0, 18, 0, 0]  # the last run's correction at its last frame, faded over 3 frames
    torch.testing.assert_close(
        out[19:23] - P[0, 19:23, 0, 0], d * torch.tensor([0.75, 0.5, 0.25, 0.0], dtype=torch.float64)
    )
    torch.testing.assert_close(out[23:], P[0, 23:, 0, 0])
    assert torch.equal(hold_runs(P, c, swing=4)[0, 5:14], P[0, 5:14])  # a gap longer than ``swing``: free


def test_a_stance_the_pelvis_outruns_is_split_by_steps():
    N = 40
    c = torch.ones(1, N, 1, dtype=torch.bool)
    root = torch.stack([torch.zeros(N), torch.linspace(0, 2.0, N)], -1)[None]  # 2 m in one stance
    got = split_long_runs(c, root, reach=0.45, gap=6)[0, :, 0]
    edges = np.flatnonzero(np.diff(np.r_[0, got.numpy().astype(int), 0]))  # run starts and ends, alternating
    runs = list(zip(edges[::2], edges[1::2]))
    assert len(runs) == 3  # 2 m / (2 x 0.45 m) -> three stances
    assert all(float(root[0, e - 1, 1] - root[0, s, 1]) <= 0.9 for s, e in runs)
    assert [b - a for (_, a), (b, _) in zip(runs, runs[1:])] == [6, 6]
    short = torch.ones(1, 8, 1, dtype=torch.bool)  # too short to split: kept
    assert torch.equal(split_long_runs(short, root[:, ::5], 0.45, 6), short)


def test_a_split_step_falls_where_the_other_foot_stands():
    N = 40
    root = torch.stack([torch.zeros(N), torch.linspace(0, 1.4, N)], -1)[None]  # one cut at ~frame 20
    c = torch.zeros(1, N, 2, dtype=torch.bool)
    c[0, :, 0] = True  # the left foot down throughout
    c[0, 20:34, 1] = True  # the right foot down at frames 20-33 only
    got = split_long_runs(c, root, reach=0.45, gap=6)
    free = (~got[0, :, 0]).nonzero().flatten().tolist()
    assert free == list(range(20, 26)), free  # moved from 17-22 (the root's half-way) under the right stance
    assert torch.equal(got[0, :, 1], c[0, :, 1])  # the right stance travels 0.47 m: whole
    alone = split_long_runs(c[..., :1], root, reach=0.45, gap=6)  # no other foot: at the half-way point
    assert (~alone[0, :, 0]).nonzero().flatten().tolist() == list(range(17, 23))


def test_gaps_too_short_for_the_way_to_the_next_hold_are_widened():
    c = _flags("1" * 10 + "00" + "1" * 10)
    P = torch.zeros(1, 22, 1, 2)
    P[0, 12:, 0, 1] = 1.0  # the next hold a metre on
    got = widen_gaps(c, P, step=0.15)[0, :, 0]
    assert int((~got).sum()) == 7 and torch.equal(got[:7], torch.ones(7, dtype=torch.bool))
    assert torch.equal(widen_gaps(c, torch.zeros(1, 22, 1, 2), 0.15), c)  # no way to go: unchanged


def walking_features(mannequin, frames=60):
    """Features of a synthetic walk on the mannequin: the pelvis moving along a turning arc at
    ~1 m/s with the legs swinging (hips and knees), so the feet move in the world."""
    from mi_msdi.body.motion import X_from_axis_angle

    t = torch.arange(frames, dtype=torch.float32) / 20.0
    s = torch.sin(2 * math.pi * 0.9 * t)
    pose = torch.zeros(frames, 21, 3)
    pose[:, 0, 0], pose[:, 1, 0] = -0.5 * s, 0.5 * s  # hips (body joints 1, 2)
    pose[:, 3, 0], pose[:, 4, 0] = 0.4 * (1 + s), 0.4 * (1 - s)  # knees (4, 5)
    orient = torch.stack([torch.zeros_like(t), 0.3 * t, torch.zeros_like(t)], -1)  # turning
    transl = torch.stack([0.2 * torch.sin(t), torch.zeros_like(t), 1.0 * t], -1)
    X = X_from_axis_angle(transl, orient, pose)
    with torch.no_grad():
        return hml.motion_to_features(X, mannequin)


def test_held_feet_stand_still_and_nothing_else_moves(mannequin):
    f = walking_features(mannequin)[None]
    contact = torch.zeros(1, len(f[0]), 4, dtype=torch.bool)
    contact[0, 5:20, 0] = contact[0, 30:45, 3] = contact[0, 10:12, 1] = True
    g = hold_feet(f, contact)
    J, H = hml.recover_joints(f)[0], hml.recover_joints(g)[0]
    feet = list(hml.FOOT_JOINTS)
    for k, (a, b) in ((0, (5, 20)), (3, (30, 45)), (1, (10, 12))):
        j = feet[k]
        held = H[a:b, j][:, [0, 2]]
        torch.testing.assert_close(held, J[a:b, j][:, [0, 2]].mean(0).expand_as(held), atol=1e-5, rtol=0)
        torch.testing.assert_close(H[:, j, 1], J[:, j, 1], atol=1e-5, rtol=0)  # heights are the network's
    free = ~contact[0]
    for k, j in enumerate(feet):  # outside the runs the feet are where they were
        torch.testing.assert_close(H[free[:, k], j], J[free[:, k], j], atol=1e-5, rtol=0)
    others = [j for j in range(hml.JOINTS) if j not in feet]
    torch.testing.assert_close(H[:, others], J[:, others], atol=1e-5, rtol=0)
    # root, rotations and labels untouched; the velocity channels are those of the held positions
    keep = torch.ones(hml.DIM, dtype=torch.bool)
    for j in feet:
        keep[hml.RIC.start + 3 * (j - 1) : hml.RIC.start + 3 * j] = False
        keep[hml.LOCAL_VEL.start + 3 * j : hml.LOCAL_VEL.start + 3 * j + 3] = False
    torch.testing.assert_close(g[..., keep], f[..., keep])
    theta, _ = hml.recover_root(g)
    vel = (rotation_about_y(-theta[0])[:-1] @ (H[1:, feet] - H[:-1, feet]).transpose(0, 1)[..., None])[..., 0]
    got = torch.stack([g[0, :-1, hml.LOCAL_VEL.start + 3 * j : hml.LOCAL_VEL.start + 3 * j + 3] for j in feet])
    torch.testing.assert_close(got, vel, atol=1e-5, rtol=0)
    assert got[0, 5:19][:, [0, 2]].abs().max() < 1e-5  # the held left ankle does not move over the ground


def test_no_contact_is_the_identity_and_the_contacts_come_from_labels_and_height(mannequin):
    f = walking_features(mannequin)[None]
    torch.testing.assert_close(hold_feet(f, torch.zeros(1, f.shape[1], 4, dtype=torch.bool)), f, atol=1e-5, rtol=0)
    J = hml.recover_joints(f)[0][:, hml.FOOT_JOINTS, 1]
    rest = J.min(0).values  # every joint's lowest point as its "standing" height
    raw = (f[0, :, hml.CONTACTS] > 0.5) | (J - rest < 0.03)
    c = FootHold(0.03, rest, smooth=0).contacts(f)[0]
    assert torch.equal(c, raw)
    assert c.any() and not c.all()
    assert torch.equal(FootHold(0.03, rest).contacts(f)[0], clean_contacts(raw[None], 1)[0])
    high = FootHold(0.03, rest - 1.0, smooth=0).contacts(f)[0]  # the floor a metre lower: only the labels count
    assert torch.equal(high, f[0, :, hml.CONTACTS] > 0.5)
    hold = FootHold(0.03, rest, below_t=500)
    torch.testing.assert_close(hold(f, t=700), f)
    assert not torch.allclose(hold(f, t=100), f)


@pytest.mark.parametrize("bad", [-0.1, 0.6])
def test_bad_hold_height_is_a_one_line_error(bad):
    from mi_msdi.prior.prior import PriorError, SampleOptions

    with pytest.raises(PriorError, match="hold_feet"):
        SampleOptions(hold_feet=bad)


def test_generate_rejects_a_bad_hold_height():
    from mi_msdi.pipeline.generate import GenerateOptions

    with pytest.raises(ValueError, match="hold_feet = -1"):
        GenerateOptions(instruction="walk to the table", out="unused", hold_feet=-1).validate()


def test_sampled_feet_stand_still_where_held(mannequin):
    """With the shipped prior, the root imposed at 1.2 m/s: where the final step held a foot, its
    recovered joint does not move."""
    from mi_msdi.prior.prior import MotionPrior, RootControl

    class Recording(FootHold):  # keeps the stances of its last call: those of the final x0
        def __call__(self, f, t=0):
            self.last = self.stances(f)
            return super().__call__(f, t)

    prior = MotionPrior.load()
    hold = Recording(0.04, prior.foot_rest_heights(mannequin))
    f = prior.sample_features(
        "a person walks forward", 80, n=2, steps=10, seed=0, control=RootControl.line(80, 1.2), hold=hold
    )
    J = hml.recover_joints(f)[..., hml.FOOT_JOINTS, :]
    c = hold.last
    step = (J[:, 1:, :, [0, 2]] - J[:, :-1, :, [0, 2]]).norm(dim=-1)
    both = c[:, 1:] & c[:, :-1]
    assert both.sum() > 20
    assert step[both].max() < 2e-3, float(step[both].max())
    X = prior.decode(f[0], mannequin)
    assert torch.isfinite(joint_positions(X, mannequin)).all()


@pytest.mark.integration
def test_held_feet_across_the_windows_of_a_long_root_only_plan(mannequin):
    """A 300-frame walk at 1.2 m/s, root imposed, no footstep plan, sampled in overlapping windows
    with the feet held: the legs step in every window (no frozen legs), the feet plant and do
    not slide, and the joints are continuous at the seams."""
    from mi_msdi.metrics.evaluate import gait_figures
    from mi_msdi.prior.prior import HOLD_FEET, MotionPrior, RootControl

    prior = MotionPrior.load()
    n = 300
    assert n > prior.max_len
    hold = FootHold(HOLD_FEET, prior.foot_rest_heights(mannequin))
    f = prior.sample_features(
        "a person walks forward", n, n=1, seed=0, steps=20, control=RootControl.line(n, 1.2), hold=hold
    )
    J = hml.recover_joints(f[0])
    jump = (J[1:] - J[:-1]).norm(dim=-1).max(-1).values
    assert jump.max() < 0.35, float(jump.max())
    g = gait_figures(hml.features_to_motion(f[0], mannequin, fit_iters=60), mannequin)
    # planted >= 0.4: the target (this sample: 0.59 with the sixteenth session's prior,
    # which plants 0.67 of the moving frames at 1.2 m/s root-only over bench/gait.py's 8 samples;
    # the fourteenth session's 0.84). Skating <= 0.2: the prior fine-tuned on the real captures
    # (twenty-first session) slides more root-only than the sixteenth session's (seeds 0-2:
    # 0.16 / 0.13 / 0.19 against 0.04 / 0.07 / 0.05; planted 0.63-0.72 against 0.62-0.69;
    # bench/RESULTS.md); generate plans footsteps by default, where both stay under 0.01
    assert g["frozen_legs"] == 0 and g["planted"] >= 0.4 and g["skating_omnicontrol"] <= 0.2, g
