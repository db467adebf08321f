import numpy as np
import pytest
import torch

from mi_msdi.assets.objects import procedural_object
from mi_msdi.body.motion import X_from_axis_angle
from mi_msdi.optimise import losses as L
from mi_msdi.optimise.msdi import MSDIConfig, MSDIOptimizer, MSDIProblem, MSDIWeights
from mi_msdi.planning.plan import Plan, Waypoint
from mi_msdi.planning.refine import Trajectory


def test_trajectory_loss_hand_computed():
    r = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0]])
    plan = torch.tensor([[0.0, 0, 1], [1.0, 2, 0], [2.0, 0, 0]])
    # middle frame: |(0,-2,0)|^2 = 4; ends: 1 + 0
    assert L.trajectory_loss(r, plan, w_middle=0.5, w_end=3.0).item() == pytest.approx(0.5 * 4 + 3.0 * 1)


def test_smoothness_loss_hand_computed_and_zero_for_quadratics():
    t = torch.arange(6.0)[:, None]
    assert L.smoothness_loss(t**2).item() == pytest.approx(0.0, abs=1e-9)
    cubic = t**3  # third difference = 6 everywhere: 3 values of 36
    assert L.smoothness_loss(cubic).item() == pytest.approx(3 * 36.0)


def test_collision_loss_hand_computed():
    h = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0]], requires_grad=True)
    n = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    o = np.array([[0.0, 0.0, -0.05], [0.0, 0.0, 0.005], [5.0, 5.0, 5.0]])  # inside, within margin, outside box
    loss, info = L.collision_loss(h, n, o, np.array([-1.0, -1, -1]), np.array([0.5, 0.5, 0.5]), margin=0.01)
    # n.(h-o) = 0.05 -> 0.05 + 0.01; -0.005 -> 0.005; the third point is outside the intersection box
    assert loss.item() == pytest.approx(0.06 + 0.005)
    assert info["points"] == 2 and info["depth"] == pytest.approx(0.05)
    loss.backward()
    assert h.grad[0, 2].item() == pytest.approx(2.0)  # both points pull h[0] along -n
    far, _ = L.collision_loss(h, n, o, np.array([5.0, 5, 5]), np.array([6.0, 6, 6]))
    assert far.item() == 0.0


def test_losses_match_finite_differences():
    torch.manual_seed(0)
    r = torch.randn(8, 3, dtype=torch.float64, requires_grad=True)
    plan = torch.randn(8, 3, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda x: L.trajectory_loss(x, plan), (r,))
    assert torch.autograd.gradcheck(lambda x: L.smoothness_loss(x), (r,))
    h = torch.randn(50, 3, dtype=torch.float64, requires_grad=True)
    n = torch.nn.functional.normalize(torch.randn(50, 3, dtype=torch.float64), dim=-1)
    o = np.random.default_rng(0).normal(size=(80, 3))
    f = lambda x: L.collision_loss(x, n, o, -np.ones(3) * 9, np.ones(3) * 9, margin=0.5)[0]  # noqa: E731
    assert torch.autograd.gradcheck(f, (h,), eps=1e-7, atol=1e-5)


def _through_box(mannequin, frames=40):
    """A straight walk (rest pose, arms down) half through a 1 m box at z = 2."""
    pose = np.zeros((frames, 21, 3))
    pose[:, 15, 2], pose[:, 16, 2] = -1.2, 1.2
    h = mannequin.floor_offset()
    trans = np.stack([np.zeros(frames), np.full(frames, h), np.linspace(0, 4, frames)], 1)
    X0 = X_from_axis_angle(trans, np.zeros((frames, 3)), pose.reshape(frames, 63))
    pelvis = (X0[:, :3] + mannequin.rest_joints()[0]).numpy()
    plan = Plan([Waypoint(0, 0, 0), Waypoint(2, 0, 4)], "a person walks forward")
    traj = Trajectory(pelvis, np.zeros(frames), 20.0, plan, np.zeros(frames, bool))
    box = procedural_object("box", position=(0.55, 0.0, 2.0), s=1.0)  # overlaps the right half of the body
    return X0, traj, box


@pytest.mark.integration
@pytest.mark.parametrize("collision,mode", [(True, "points"), (True, "sdf"), (False, "points")])
def test_collision_term_removes_penetration(mannequin, collision, mode):
    from mi_msdi.metrics.evaluate import penetration

    X0, traj, box = _through_box(mannequin)
    before, _ = penetration(X0, mannequin, [box])
    assert before > 0.05
    weights = MSDIWeights(lambda_traj=0.02, lambda_traj_end=1.0, lambda_smooth=10.0, lambda_collision=100.0)
    # the sampled points converge more slowly: at 120 iterations 1.03 cm remained in one frame
    # of 40 on one CPU (AMD EPYC, 2026-12-19) and none on another; at 200, none
    iterations = 200 if mode == "points" else 120
    cfg = MSDIConfig(
        iterations=iterations,
        lr=0.02,
        weights=weights.without("contacts", *([] if collision else ["collision"])),
        human_points=2500,
        collision=mode,
    )
    X, hist = MSDIOptimizer(MSDIProblem(mannequin, "a person walks forward", traj, [box], prior=None), cfg).run(
        X0, progress=False
    )
    after, frac = penetration(X, mannequin, [box])
    if collision:
        assert after <= 0.01, after
    else:
        assert after > 0.05
    assert np.isfinite(X.numpy()).all() and len(hist) == iterations


def test_sdf_collision_builds_its_graph_only_where_the_hinge_is_active(mannequin):
    """The optimiser poses with autograd only the frames x points within the margin; the loss and
    its gradient w.r.t. X equal those of every collision point of every frame."""
    from mi_msdi.body.motion import body_inputs

    X0, traj, box = _through_box(mannequin)
    cfg = MSDIConfig(iterations=1, human_points=2500, collision="sdf")
    opt = MSDIOptimizer(MSDIProblem(mannequin, "a person walks forward", traj, [box], prior=None), cfg)
    sdf = opt.obj_sdf[0]
    X = X0.clone().requires_grad_(True)
    frames = torch.arange(len(X))
    pruned = opt._sdf_collision(body_inputs(X), frames, sdf, 0.01)
    full = L.sdf_collision_loss(mannequin.posed_points(*body_inputs(X), opt.vidx), sdf, 0.01)[0]
    assert full > 0
    torch.testing.assert_close(pruned, full, rtol=1e-5, atol=0)
    (gp,) = torch.autograd.grad(pruned, X)
    (gf,) = torch.autograd.grad(full, X)
    torch.testing.assert_close(gp, gf, rtol=0, atol=1e-6 * float(gf.abs().max()))  # float32 sums in another order


def test_nan_guard_skips_bad_steps(mannequin, capsys):
    X0, traj, box = _through_box(mannequin, 12)
    opt = MSDIOptimizer(
        MSDIProblem(mannequin, "x", traj, [], prior=None),
        MSDIConfig(iterations=3, weights=MSDIWeights().without("collision")),
    )
    real = opt.terms

    def poisoned(X, it, gen):
        out = real(X, it, gen)
        if it == 1:
            out["traj"] = out["traj"] * float("nan")
        return out

    opt.terms = poisoned
    X, hist = opt.run(X0, progress=False)
    assert torch.isfinite(X).all() and hist[1].get("skipped") == 1
    assert "skipped 1 iteration" in capsys.readouterr().out


@pytest.mark.integration
def test_kill_and_resume_gives_the_same_motion(mannequin, tmp_path):
    X0, traj, box = _through_box(mannequin, 24)
    cfg = MSDIConfig(iterations=12, checkpoint_every=4, human_points=800)
    problem = MSDIProblem(mannequin, "x", traj, [box], prior=None)
    full, _ = MSDIOptimizer(problem, cfg).run(X0, progress=False)
    ck = str(tmp_path / "ck.pt")
    MSDIOptimizer(problem, cfg).run(X0, checkpoint=ck, progress=False, stop_after=8)  # "killed" after 8
    resumed, hist = MSDIOptimizer(problem, cfg).run(X0, checkpoint=ck, resume=True, progress=False)
    assert len(hist) == 12
    torch.testing.assert_close(resumed, full, atol=1e-6, rtol=0)


def test_msds_ignores_heights_where_the_plan_prescribes_them(mannequin):
    """A seated or airborne pelvis (height prescribed) is not pulled back to standing height by the
    prior through the root height or the joint heights of HumanML3D's positions."""
    from mi_msdi.body import features as hml

    _, traj, _ = _through_box(mannequin)
    traj.height_known[30:] = True  # e.g. sitting down over the last 10 frames
    w = MSDIOptimizer(MSDIProblem(mannequin, "x", traj, [], prior=None), MSDIConfig(iterations=1)).feature_weight
    ys = list(range(hml.RIC.start + 1, hml.RIC.stop, 3))
    assert w[30:, 3].eq(0).all() and w[30:][:, ys].eq(0).all()
    assert w[:30].eq(1).all() and w[30:, hml.ROT].eq(1).all() and w[30:, hml.RIC.start].eq(1).all()


def test_collision_loss_over_frames_equals_the_loss_of_each_frame():
    """All frames at once (one KD-tree, frame-tagged) = the sum of one-frame losses, whose nearest
    neighbours a brute-force torch.cdist gives; gradients too."""
    g = torch.Generator().manual_seed(3)
    F, M = 6, 200
    h = (
        torch.rand(F, M, 3, generator=g, dtype=torch.float64)
        + torch.arange(F, dtype=torch.float64)[:, None, None] * 0.2
    )
    h.requires_grad_(True)
    n = torch.nn.functional.normalize(torch.randn(F, M, 3, generator=g, dtype=torch.float64), dim=-1)
    o = np.random.default_rng(1).uniform(0.3, 1.5, size=(500, 3))
    omin, omax = np.array([0.3, 0.3, 0.3]), np.array([1.5, 1.5, 1.5])
    total, info = L.collision_loss(h, n, o, omin, omax, margin=0.02)

    def brute(i):  # one frame by exhaustive nearest neighbours
        lo = np.maximum(h[i].detach().numpy().min(0), omin)
        hi = np.minimum(h[i].detach().numpy().max(0), omax)
        q = torch.from_numpy(o[np.all((o >= lo) & (o <= hi), 1)])
        j = torch.cdist(q, h[i].detach()).argmin(1)
        s = (n[i][j] * (h[i][j] - q)).sum(-1)
        return (torch.clamp(s, min=-0.02) + 0.02).sum(), len(q)

    parts = [brute(i) for i in range(F)]
    ref = sum(p[0] for p in parts)
    assert info["points"] == sum(p[1] for p in parts) > 0
    assert total.item() == pytest.approx(ref.item(), rel=1e-12)
    (g1,) = torch.autograd.grad(total, h)
    (g2,) = torch.autograd.grad(ref, h)
    assert torch.allclose(g1, g2)
    single, _ = L.collision_loss(h[2], n[2], o, omin, omax, margin=0.02)
    assert single.item() == pytest.approx(parts[2][0].item(), rel=1e-12)


def test_collision_reach_drops_only_points_far_from_the_body():
    """Object points farther than ``reach`` from every human point of their frame are not paired;
    the rest cost what the unbounded loss charges them (brute force)."""
    g = torch.Generator().manual_seed(7)
    F, M = 3, 150
    h = torch.rand(F, M, 3, generator=g, dtype=torch.float64) * 0.5
    n = torch.nn.functional.normalize(torch.randn(F, M, 3, generator=g, dtype=torch.float64), dim=-1)
    o = np.random.default_rng(3).uniform(-0.5, 1.0, size=(600, 3))
    box = (np.full(3, -0.5), np.full(3, 1.0))
    loss, info = L.collision_loss(h, n, o, *box, margin=0.05, reach=0.1)
    ref, count = 0.0, 0
    for f in range(F):
        lo, hi = np.maximum(h[f].numpy().min(0), box[0]), np.minimum(h[f].numpy().max(0), box[1])
        q = torch.from_numpy(o[np.all((o >= lo) & (o <= hi), 1)])
        d, j = torch.cdist(q, h[f]).min(1)
        keep = d <= 0.1
        s = (n[f][j[keep]] * (h[f][j[keep]] - q[keep])).sum(-1)
        ref += float((torch.clamp(s, min=-0.05) + 0.05).sum())
        count += int(keep.sum())
    assert 0 < info["points"] == count < L.collision_loss(h, n, o, *box, margin=0.05)[1]["points"]
    assert loss.item() == pytest.approx(ref, rel=1e-12)


def test_signed_distance_grid_agrees_with_libigl_and_differentiates_like_finite_differences():
    """The grid of a procedural chair (overlapping boxes) reads back libigl's winding-number signed
    distance within half the spacing; inside a leg and the seat is negative; d/dpoint of the hinge loss
    is the finite difference of the interpolated field."""
    import igl

    chair = procedural_object("chair", position=(0.0, 0.0, 0.0))
    V, Fc = np.asarray(chair.mesh.vertices), np.asarray(chair.mesh.faces, np.int64)
    grid = L.SignedDistanceGrid.of_mesh(V, Fc, spacing=0.01, pad=0.1)
    lo, hi = V.min(0), V.max(0)
    P = np.random.default_rng(0).uniform(lo - 0.08, hi + 0.08, (4000, 3))
    ref = igl.signed_distance(P, V, Fc, sign_type=igl.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER)[0]
    got = grid(torch.from_numpy(P)).numpy()
    err = np.abs(got - ref)  # trilinear interpolation is exact on flat parts, off by < spacing/2 at edges
    assert err.max() <= 0.005 and np.median(err) <= 1e-4, (err.max(), np.median(err))
    seat = chair.support_height()
    centre = (lo + hi) / 2
    inside = torch.tensor([[centre[0], seat - 0.01, centre[2]]], dtype=torch.float64)  # just under the seat top
    assert float(grid(inside)) < 0 and float(grid(inside + torch.tensor([0.0, 0.05, 0.0], dtype=torch.float64))) > 0
    x = torch.from_numpy(P[:50].copy()).requires_grad_(True)
    f = lambda y: L.sdf_collision_loss(y, grid, margin=0.05)[0]  # noqa: E731
    f(x).backward()
    eps = 1e-5
    for i, c in [(0, 0), (3, 1), (7, 2), (11, 1), (20, 0)]:
        e = torch.zeros_like(x)
        e[i, c] = eps
        fd = (f(x.detach() + e) - f(x.detach() - e)) / (2 * eps)
        assert float(x.grad[i, c]) == pytest.approx(float(fd), abs=1e-4)
    loss, info = L.sdf_collision_loss(torch.from_numpy(P), grid, margin=0.0)
    assert info["points"] == int((got < 0).sum()) and info["depth"] == pytest.approx(float(-got.min()))


def test_the_heading_term_holds_the_facing_on_every_frame(mannequin):
    """The heading term pulls the body toward the plan's facing where it walks, where it turns on
    the spot and where it stands after the turn: held only where the root moved or the plan turned,
    a 90-degree turn on the spot ran on and ended 14 degrees past the plan (bench/RESULTS.md)."""
    n = 60
    pelvis = np.zeros((n, 3))
    pelvis[:20, 2] = np.linspace(0, 1.5, 20)  # walks 1.5 m, then stands
    pelvis[20:, 2] = 1.5
    heading = np.zeros(n)
    heading[30:50] = np.linspace(0, np.pi / 2, 20)  # then turns 90 degrees on the spot and stands
    heading[50:] = np.pi / 2
    traj = Trajectory(
        pelvis, heading, 20.0, Plan([Waypoint(0, 0, 0), Waypoint(1, 0, 1.5)], "a person turns"), np.zeros(n, bool)
    )
    off = {f"lambda_{k}": 0.0 for k in ("msds", "traj", "smooth", "collision", "feet", "skate", "steps")}
    opt = MSDIOptimizer(
        MSDIProblem(mannequin, "a person turns right", traj, [], prior=None), MSDIConfig(weights=MSDIWeights(**off))
    )
    yaw = torch.tensor(heading + 0.3, dtype=torch.float32)  # the body 17 degrees past the plan on every frame
    X = X_from_axis_angle(
        torch.tensor(pelvis, dtype=torch.float32) - opt.rest_pelvis,
        torch.stack([torch.zeros(n), yaw, torch.zeros(n)], 1),
        torch.zeros(n, 63),
    ).requires_grad_()
    terms = opt.terms(X, 0, torch.Generator().manual_seed(0))
    assert set(terms) == {"heading"}
    (g,) = torch.autograd.grad(terms["heading"], X)
    per_frame = g.abs().sum(1)
    assert (per_frame[:20] > 0).all() and (per_frame[30:50] > 0).all()  # walking, turning
    assert (per_frame[20:30] > 0).all() and (per_frame[50:] > 0).all()  # standing before and after the turn
    assert float(terms["heading"].detach()) == pytest.approx(
        2.0 * n * (1 - np.cos(0.3)), rel=0.05
    )  # (the rest pose faces within 1 deg of +Z)


def test_a_runs_flight_holds_no_foot_on_the_floor(mannequin):
    """With a footstep plan, the feet term (the lower foot on its support) leaves out the frames
    where the plan has no foot on the ground: a run's flight phases."""
    from mi_msdi.planning.footsteps import plan_footsteps
    from mi_msdi.prior.prior import line_path
    from mi_msdi.stages.feet import footstep_options

    pelvis, heading = line_path(60, 3.0, height=0.95)
    fs = plan_footsteps(pelvis, heading, 20.0, footstep_options(mannequin))
    flight = ~fs.stance.any(1)
    assert flight.sum() >= 5  # a run at 3 m/s leaves the ground between its steps
    traj = Trajectory(
        pelvis,
        heading,
        20.0,
        Plan([Waypoint(0, 0, 0), Waypoint(1, 0, float(pelvis[-1, 2]))], "a person runs forward", gait="run"),
        np.zeros(60, bool),
    )
    opt = MSDIOptimizer(
        MSDIProblem(mannequin, "a person runs forward", traj, [], prior=None, footsteps=fs), MSDIConfig()
    )
    active = opt.support[1].numpy()
    assert (active[flight] == 0).all() and (active[~flight] == 1).all()
    walk = line_path(60, 1.2, height=0.95)  # a walk always has a foot down: every frame holds one
    fs_walk = plan_footsteps(*walk, 20.0, footstep_options(mannequin))
    traj_walk = Trajectory(
        walk[0],
        walk[1],
        20.0,
        Plan([Waypoint(0, 0, 0), Waypoint(1, 0, float(walk[0][-1, 2]))], "a person walks forward"),
        np.zeros(60, bool),
    )
    opt = MSDIOptimizer(
        MSDIProblem(mannequin, "a person walks forward", traj_walk, [], prior=None, footsteps=fs_walk), MSDIConfig()
    )
    assert (opt.support[1] == 1).all()
