"""Footstep planning (mi_msdi.planning.footsteps), the feet as known feature channels
(JointControl), the footstep-following pass, and what footstep conditioning does to the
shipped prior's legs."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from mi_msdi.planning.footsteps import FootstepOptions, cadence, observed_footsteps, plan_footsteps, sole_points
from mi_msdi.prior.prior import line_path

FPS = 20.0


@pytest.fixture(scope="module")
def walk_motion():
    """A held-out corpus walk (80 frames) shipped with the prior's evaluation windows."""
    import os

    from mi_msdi.prior.prior import default_checkpoint

    ref = np.load(os.path.join(os.path.dirname(default_checkpoint()), "prior_eval_windows.npz"))
    assert str(ref["texts"][0]) == "a person walks forward"
    return torch.from_numpy(ref["X"][0]).float()


def _line(speed, frames=160):
    return line_path(frames, speed, height=0.95)


def test_cadence_rises_with_speed_within_the_ranges_of_real_walking_and_running():
    v = np.linspace(0.0, 4.0, 81)
    c = cadence(v)
    assert np.all(np.diff(c) >= 0)
    assert 1.6 <= float(cadence(0.9)) <= 1.9 and 1.9 <= float(cadence(1.4)) <= 2.1  # walking
    assert 2.6 <= float(cadence(3.0)) <= 3.0  # running


@pytest.mark.parametrize("speed", [0.6, 0.9, 1.2, 1.5, 3.0])
def test_a_straight_walk_alternates_feet_and_keeps_stance_feet_still(speed):
    pelvis, heading = _line(speed)
    o = FootstepOptions()
    fs = plan_footsteps(pelvis, heading, FPS, o)
    feet = [s.foot for s in fs.steps]
    assert feet[:-1] and all(a != b for a, b in zip(feet[:-2], feet[1:-1]))  # alternating (the last may close up)
    # in stance the toes do not move at all and sit at the toe height above the floor
    for f in (0, 1):
        st = fs.stance[:, f]
        both = st[1:] & st[:-1]
        assert np.abs(np.diff(fs.toe[:, f], axis=0))[both].max() < 1e-9
        assert np.allclose(fs.toe[st, f, 1], o.toe_height)
    # never below the floor; the ankles never further from the pelvis's ground point than a stride
    assert fs.toe[..., 1].min() >= o.toe_height - 1e-9 and fs.ankle[..., 1].min() >= o.ankle_height - 1e-9
    ahead = np.abs(fs.ankle[..., 2] - pelvis[:, None, 2])
    assert ahead.max() < 0.75 * float(speed) / float(cadence(speed)) + 0.25
    # side by side where the root stops: lateral spacing, no fore-aft stagger beyond the closing distance
    end = fs.ankle[-1]
    assert abs(abs(end[0, 0] - end[1, 0]) - 2 * o.lateral) < 1e-6
    assert abs(end[0, 2] - end[1, 2]) <= 2 * o.close_distance


def _unplanted(fs, pelvis):
    """Moving frames (pelvis > 0.3 m/s) in which neither foot's ankle and toe both move < 0.2 m/s
    horizontally: what the planted-foot fraction (mi_msdi.metrics.motion.gait) counts against."""
    speed = lambda p: np.linalg.norm(np.diff(p[..., [0, 2]], axis=0), axis=-1) * FPS  # noqa: E731
    slower = np.maximum(speed(fs.ankle), speed(fs.toe)).min(1)
    moving = np.linalg.norm(np.diff(pelvis[:, [0, 2]], axis=0), axis=1) * FPS > 0.3
    return int((moving & (slower >= 0.2)).sum()), int(moving.sum())


@pytest.mark.parametrize("speed", [0.9, 1.2, 1.5])
def test_a_walking_foot_sets_down_before_the_other_lifts_so_one_is_always_planted(speed):
    pelvis, heading = _line(speed)
    fs = plan_footsteps(pelvis, heading, FPS)
    bad, moving = _unplanted(fs, pelvis)
    assert moving > 100 and bad == 0
    # and no toe slides along the floor at toe-off or touch-down (OmniControl's skating ratio)
    from mi_msdi.metrics.motion import skating_ratio

    J = np.zeros((len(pelvis), 22, 3))
    J[:, 0], J[:, 10], J[:, 11] = pelvis, fs.toe[:, 0], fs.toe[:, 1]
    assert skating_ratio(J, FootstepOptions().toe_height) <= 0.02
    # a swing that reaches its spot only at touch-down slides into it while the other foot pivots
    # on its toes: then the hand-over frames have no planted foot (8-16 of them here)
    bad, _ = _unplanted(plan_footsteps(pelvis, heading, FPS, FootstepOptions(arrive=1.0)), pelvis)
    assert bad >= 3


@pytest.mark.parametrize("speed", [0.6, 1.2])
def test_the_footsteps_a_motion_takes_are_read_back_from_its_feet(speed):
    """observed_footsteps of a plan's own feet: stances only where the plan stands (its stance
    also counts the heel rise, whose ankle moves), and the same steps, each landing where planned."""
    pelvis, heading = _line(speed)
    fs = plan_footsteps(pelvis, heading, FPS, FootstepOptions())
    got = observed_footsteps(fs.ankle, fs.toe, FPS)
    assert np.array_equal(got.ankle, fs.ankle) and np.all(got.weight == 1.0)
    assert (got.stance & ~fs.stance).mean() < 0.02 and (fs.stance & ~got.stance).mean() < 0.25
    planned = [(s.foot, s.land) for s in fs.steps if 0 < s.lift and s.land < len(pelvis)]
    seen = [(s.foot, s.land) for s in got.steps]
    assert len(seen) == len(planned)
    assert all(a == c and abs(b - d) <= 2 for (a, b), (c, d) in zip(seen, planned)), (seen, planned)
    for s in got.steps:
        assert np.allclose(s.position, fs.ankle[s.land, s.foot])
        assert not got.stance[s.lift : s.land, s.foot].any() and got.stance[s.land, s.foot]
    standing = observed_footsteps(np.repeat(fs.ankle[:1], 30, 0), np.repeat(fs.toe[:1], 30, 0), FPS)
    assert standing.stance.all() and not standing.steps


def test_without_a_plan_msdi_keeps_the_held_samples_own_feet(mannequin, walk_motion):
    from mi_msdi.body.motion import joint_positions
    from mi_msdi.stages.feet import own_feet

    assert own_feet(walk_motion, mannequin, 0.0) is None  # not held while sampling: nothing to keep
    fs = own_feet(walk_motion, mannequin, 0.04)
    J = joint_positions(walk_motion, mannequin).detach().numpy()
    assert fs.frames == len(walk_motion) and np.allclose(fs.toe, J[:, [10, 11]], atol=1e-6)
    assert fs.steps and fs.stance.any(axis=0).all()  # the corpus walk steps with both feet


def test_steps_per_second_follow_the_cadence_of_the_speed():
    rates = []
    for v in (0.6, 0.9, 1.2, 1.5):
        fs = plan_footsteps(*_line(v, 400), FPS)
        cruise = [s for s in fs.steps if 60 < s.lift < 320]
        rates.append(len(cruise) / ((cruise[-1].lift - cruise[0].lift) / FPS) * (len(cruise) - 1) / len(cruise))
        assert abs(rates[-1] - float(cadence(v))) < 0.1, (v, rates[-1])
    assert np.all(np.diff(rates) > 0)


def test_standing_still_takes_no_step_and_turning_on_the_spot_does():
    n = 80
    pelvis = np.tile([[0.3, 0.95, -0.2]], (n, 1))
    fs = plan_footsteps(pelvis, np.zeros(n), FPS)
    assert not fs.steps and fs.stance.all()
    u = np.clip((np.arange(n) - 10) / 40, 0, 1)
    turn = np.pi * (3 * u**2 - 2 * u**3)
    fs = plan_footsteps(pelvis, turn, FPS)
    assert len(fs.steps) >= 2
    left, right = fs.ankle[-1, 0], fs.ankle[-1, 1]
    assert left[0] < right[0]  # facing -Z now: the left foot is on -X


@pytest.mark.parametrize("edge", [1.9, 2.0, 2.1, 2.2, 2.3])
def test_feet_land_on_the_surface_under_them_and_the_plan_lets_go_where_told(edge):
    pelvis, heading = _line(0.9)
    top = 0.3

    def ground(xz):
        return np.where(xz[:, 1] > edge, top, 0.0)

    o = FootstepOptions()
    fs = plan_footsteps(pelvis, heading, FPS, o, ground=ground, free_from=120)
    st = fs.stance & (fs.weight > 0)
    on = st & (fs.toe[..., 2] > edge + 0.05)
    assert on.any() and np.allclose(fs.toe[on][:, 1], top + o.toe_height)
    # no sole half over the edge while standing, none below the surface under it while swinging
    under = ground(sole_points(fs.ankle[..., [0, 2]], np.zeros((len(fs.ankle), 2)), o).reshape(-1, 2))
    under = under.reshape(len(fs.ankle), 2, -1)
    flat = st & (np.abs(fs.ankle[..., 1] - fs.toe[..., 1] - (o.ankle_height - o.toe_height)) < 1e-9)
    assert np.ptp(under, axis=-1)[flat].max() <= 0.01
    assert (fs.ankle[..., 1] - under.max(-1) - o.ankle_height)[~fs.stance].min() >= -1e-9
    assert np.allclose(fs.weight[:120], 1) and np.allclose(fs.weight[123:], 0)


@pytest.mark.parametrize("top", [0.2, 0.5])
def test_a_foot_on_the_floor_stands_back_from_a_rise_by_a_share_of_its_height(top):
    """Walking into a rise at z = 2 m: every flat floor stance keeps its toes (and their 4-cm
    margin) 0.4 x the rise back from the face (the default ``knee_room``; a foot 8 cm before a 0.5-m
    box put the stance knee 4 cm into it); without the room the last stance before the 0.5-m rise
    stands closer."""
    from mi_msdi.planning.footsteps import level_spot

    pelvis, heading = _line(0.9)

    def ground(xz):
        return np.where(xz[:, 1] > 2.0, top, 0.0)

    def nearest_toes(o):
        fs = plan_footsteps(pelvis, heading, FPS, o, ground=ground)
        flat = np.abs(fs.ankle[..., 1] - fs.toe[..., 1] - (o.ankle_height - o.toe_height)) < 1e-9  # not on its toes
        st = fs.stance & (fs.weight > 0) & flat & (fs.ankle[..., 1] < top / 2)  # standing flat on the floor
        assert st.any()
        return float(fs.ankle[..., 2][st].max()) + o.sole[1] + 0.04

    o = FootstepOptions()
    bound = 2.0 - 0.4 * top + 0.02  # the room, to the 2-cm steps of the search
    assert nearest_toes(o) <= bound
    if top == 0.5:
        assert nearest_toes(replace(o, knee_room=0.0)) > bound
    p, h = level_spot(np.array([0.0, 2.0 - o.sole[1] - 0.06]), 0.0, ground, o)  # toes 6 cm before the face
    assert h == 0.0 and p[1] + o.sole[1] + 0.04 <= bound
    p, h = level_spot(np.array([0.0, 2.0 - o.sole[1] - 0.06]), 0.0, ground, replace(o, knee_room=0.0))
    assert p[1] == pytest.approx(2.0 - o.sole[1] - 0.06)  # without the room: where it was (it fits)


def test_joint_control_equals_the_features_of_a_real_motion(mannequin, walk_motion):
    """The feet's channels that JointControl builds from world positions, the root path and its
    heading are the feature channels joints_to_features computes (RIC, velocities, contacts)."""
    from mi_msdi.body import features as hml
    from mi_msdi.body.motion import joint_positions
    from mi_msdi.prior.prior import JointControl

    X = walk_motion
    with torch.no_grad():
        J = joint_positions(X, mannequin).double()
        f = hml.motion_to_features(X.double(), mannequin)
        theta = hml.heading_angle(J, sigma=0.0)  # the body's facing: the control smooths it into the root frame
    joints = (7, 8, 10, 11)
    jc = JointControl.from_world(J[:, joints].numpy(), joints, np.ones((len(J), 4)), J[:, 0].numpy(), theta.numpy())
    m = jc.mask > 0
    assert int(m.sum()) == len(J) * 4 * (3 + 3 + 1)
    assert torch.allclose(jc.value[m], f.float()[m], atol=1e-4)  # (the smoothed heading given as the facing: 4e-3 off)


def test_follow_footsteps_puts_the_feet_on_the_plan_and_lowers_the_pelvis_only_as_needed(mannequin, walk_motion):
    from mi_msdi.body.motion import joint_positions
    from mi_msdi.optimise.footlock import follow_footsteps
    from mi_msdi.stages.feet import footstep_options

    X = walk_motion
    with torch.no_grad():
        J = joint_positions(X, mannequin)
    o = footstep_options(mannequin)
    fs = plan_footsteps(J[:, 0].numpy(), np.zeros(len(J)), FPS, o)
    w = np.ones((len(J), 2))
    w[:10] = 0.0  # free feet stay where they were
    Y = follow_footsteps(X, mannequin, torch.as_tensor(fs.ankle), torch.as_tensor(fs.toe), torch.as_tensor(w))
    with torch.no_grad():
        K = joint_positions(Y, mannequin)
    held = torch.as_tensor(w[:, 0] > 0)
    assert (K[held][:, [7, 8]] - torch.as_tensor(fs.ankle, dtype=K.dtype)[held]).norm(dim=-1).max() < 0.01
    d_plan = torch.as_tensor(fs.toe - fs.ankle, dtype=K.dtype)
    d_got = K[:, [10, 11]] - K[:, [7, 8]]
    cos = (d_plan * d_got).sum(-1) / (d_plan.norm(dim=-1) * d_got.norm(dim=-1))
    assert cos[held].min() > 0.999  # the feet point where the plan points them
    assert torch.allclose(K[~held][:, [7, 8]], J[~held][:, [7, 8]], atol=1e-4)
    dip = J[:, 0, 1] - K[:, 0, 1]
    assert dip.min() > -1e-5 and dip.max() < 0.15  # the pelvis only goes down, and not far
    # planted feet stand on the floor on the whole sole: no vertex below it, the lowest on it
    from mi_msdi.body.motion import body_inputs

    with torch.no_grad():
        V, _ = mannequin.surface_points(*body_inputs(Y), torch.arange(len(mannequin.rest_vertices())))
    both = torch.as_tensor(fs.stance.all(1) & (w > 0).all(1))
    low = V[both][..., 1].min(-1).values
    assert low.min() > -0.005 and low.max() < 0.01, (low.min(), low.max())
    assert V[torch.as_tensor((w > 0).all(1))][..., 1].min() > -0.005  # nor in swing or heel-off (toes bend, not dig in)


@pytest.mark.integration
def test_footstep_conditioned_prior_steps_at_the_planned_rate_without_skating(mannequin):
    """The shipped prior with the feet's channels inpainted from a footstep plan (and the root from
    the line): the sampled legs themselves step, at a rate that rises with speed, with feet
    planted and (nearly) no OmniControl skating, before any foot-lock pass."""
    from mi_msdi.body import features as hml
    from mi_msdi.metrics.evaluate import gait_figures
    from mi_msdi.stages.feet import feet_control, footstep_options
    from mi_msdi.prior.prior import MotionPrior, RootControl

    prior = MotionPrior.load()
    o = footstep_options(mannequin)
    got = {}
    for v in (0.6, 1.5):
        pelvis, heading = line_path(120, v, height=0.95)
        fs = plan_footsteps(pelvis, heading, FPS, o)
        f = prior.sample_features(
            "a person walks forward",
            120,
            n=2,
            seed=1,
            control=RootControl.from_path(pelvis, heading),
            joints=feet_control(fs, pelvis, heading),
        )
        figs = [gait_figures(hml.features_to_motion(fi, mannequin, fit_iters=60), mannequin) for fi in f]
        got[v] = {k: float(np.median([g[k] for g in figs])) for k in ("steps_per_s", "planted", "skating_omnicontrol")}
    assert got[1.5]["steps_per_s"] >= got[0.6]["steps_per_s"] + 0.3, got
    assert 1.4 <= got[1.5]["steps_per_s"] <= 2.2, got
    assert all(g["planted"] >= 0.6 and g["skating_omnicontrol"] <= 0.10 for g in got.values()), got


def test_root_control_pulls_a_free_height_softly_and_keeps_a_prescribed_one():
    from mi_msdi.prior.prior import PriorError, RootControl

    pelvis, heading = _line(1.0, 40)
    known = np.zeros(40, bool)
    known[30:] = True
    c = RootControl.from_path(pelvis, heading, known, height_pull=0.5)
    assert torch.allclose(c.mask[:30, 3], torch.full((30,), 0.5)) and torch.all(c.mask[30:, 3] == 1)
    assert torch.allclose(c.value[:, 3], torch.full((40,), 0.95))
    assert torch.all(RootControl.from_path(pelvis, heading).mask[:, 3] == 0)
    with pytest.raises(PriorError, match="height_pull"):
        RootControl.from_path(pelvis, heading, height_pull=1.0)


@pytest.mark.integration
def test_footsteps_carry_across_the_windows_of_a_long_plan(mannequin):
    """A 300-frame walk (longer than the prior's trained length, sampled in overlapping windows)
    with its footstep plan: the feet follow the plan in every window and the joints are
    continuous at the seams."""
    from mi_msdi.body import features as hml
    from mi_msdi.metrics.evaluate import gait_figures
    from mi_msdi.stages.feet import feet_control, footstep_options
    from mi_msdi.prior.prior import MotionPrior, RootControl

    prior = MotionPrior.load()
    n = 300
    assert n > prior.max_len
    pelvis, heading = line_path(n, 1.2, height=0.95)
    fs = plan_footsteps(pelvis, heading, FPS, footstep_options(mannequin))
    f = prior.sample_features(
        "a person walks forward",
        n,
        n=1,
        seed=0,
        steps=20,
        control=RootControl.from_path(pelvis, heading),
        joints=feet_control(fs, pelvis, heading),
    )
    J = hml.recover_joints(f[0])
    plan = torch.as_tensor(fs.ankle - pelvis[:1, None] * np.array([1, 0, 1]), dtype=J.dtype)
    assert (J[:, [7, 8]] - plan).norm(dim=-1).max() < 0.02  # the feet are where the plan puts them
    jump = (J[1:] - J[:-1]).norm(dim=-1).max(-1).values  # per-frame joint displacement
    assert jump.max() < 0.35  # no seam pops (a foot swings at most ~0.3 m per frame at 1.2 m/s)
    g = gait_figures(hml.features_to_motion(f[0], mannequin, fit_iters=60), mannequin)
    assert g["frozen_legs"] == 0 and g["planted"] >= 0.4, g  # decoded to X (rotations fitted), before any foot lock


def test_sample_cli_walks_a_line_at_the_asked_speed(tmp_path, mannequin):
    """``mi-msdi sample TEXT --speed V``: the root and a footstep plan imposed on a straight line;
    the written motion walks at that speed with planted feet and a walking cadence, and a bad
    speed is refused in one line."""
    from mi_msdi.body.motion import joint_positions, load_motion
    from mi_msdi.cli import main
    from mi_msdi.metrics import motion as M

    out = str(tmp_path / "walk.npz")
    assert (
        main(["sample", "a person walks forward", "--speed", "1.2", "--frames", "100", "--steps", "20", "--out", out])
        == 0
    )
    with torch.no_grad():
        g = M.gait(joint_positions(load_motion(out).X, mannequin))
    assert abs(g["median_speed"] - 1.2) < 0.05 and g["planted"] >= 0.8 and 1.4 <= g["steps_per_s"] <= 2.2, g
    with pytest.raises(SystemExit) as e:
        main(["sample", "a person walks", "--speed", "-1", "--out", out])
    assert e.value.code == 2


def _accelerating_run(frames=80, top=3.0, ramp=1.0):
    """A straight path along +Z from standing to ``top`` m/s over ``ramp`` seconds, then steady."""
    t = np.arange(frames) / FPS
    v = np.minimum(t / ramp, 1.0) * top
    z = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 / FPS)])
    pelvis = np.stack([np.zeros(frames), np.full(frames, 0.95), z], 1)
    return pelvis, np.zeros(frames)


def test_a_run_keeps_its_stance_feet_and_held_swings_within_the_legs_reach(mannequin):
    """Accelerating into a 3 m/s run: every stance foot is within reach of a standing leg (no more
    than ``run_ahead`` / ``run_behind`` plus one frame's travel from the pelvis along the path,
    where the half-step heel strike put them 0.5 m ahead and the long stances of the walk-to-run
    hand-over 1.2 m behind); the held ends of running swings are within the leg's reach of the
    hip, and the middle of them is left free."""
    from mi_msdi.stages.feet import footstep_options
    from mi_msdi.planning.footsteps import hip_joints

    o = footstep_options(mannequin)
    pelvis, heading = _accelerating_run()
    fs = plan_footsteps(pelvis, heading, FPS, o)
    run = [s for s in fs.steps if s.run]
    assert len(run) >= 4
    fast = np.gradient(pelvis[:, 2]) * FPS >= 2.0
    along = fs.ankle[..., 2] - pelvis[:, None, 2]  # + ahead of the pelvis
    step = 3.0 / FPS
    for f in (0, 1):
        st = fs.stance[:, f] & fast
        st[max(s.land for s in fs.steps if s.foot == f) :] = False  # the path ends at speed: its last stance runs on
        assert along[st, f].max() <= o.run_ahead + step + 1e-6
        assert along[st, f].min() >= -(o.run_behind + step) - 1e-6
    hips = hip_joints(pelvis, heading, o)
    reach = np.linalg.norm(fs.ankle - hips, axis=-1)
    held = (fs.weight > 0) & ~fs.stance
    for s in run:
        mid = (s.lift + s.land) // 2
        assert fs.weight[mid, s.foot] == 0.0
        assert reach[s.lift : s.land, s.foot][held[s.lift : s.land, s.foot]].max() <= o.leg + 1e-6


def test_the_pelvis_dips_for_standing_legs_only(mannequin, walk_motion):
    """A swing foot planned out of reach does not take the pelvis down (given the plan's stance);
    the same target for a standing foot does."""
    from mi_msdi.body.motion import joint_positions
    from mi_msdi.optimise.footlock import follow_footsteps

    X = walk_motion[:20]
    J = joint_positions(X, mannequin)
    ankle = J[:, [7, 8]].clone()
    toe = J[:, [10, 11]].clone()
    ankle[:, 0, 2] -= 0.9  # the left ankle 0.9 m behind: no leg reaches it
    toe[:, 0, 2] -= 0.9
    w = torch.ones(len(X), 2)
    swing = torch.zeros(len(X), 2, dtype=torch.bool)
    swing[:, 1] = True  # the right foot stands, the left swings
    free = joint_positions(follow_footsteps(X, mannequin, ankle, toe, w, stance=swing), mannequin)
    assert float((J[:, 0, 1] - free[:, 0, 1]).abs().max()) < 1e-4
    stood = joint_positions(follow_footsteps(X, mannequin, ankle, toe, w, stance=~swing), mannequin)
    assert float((J[:, 0, 1] - stood[:, 0, 1]).min()) > 0.1
