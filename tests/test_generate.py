"""End to end on the embedded defaults (shipped prior, built-in planner, mannequin, procedural
human and object), tiny settings."""

import math
import json
import os

import numpy as np
import pytest
import torch

from mi_msdi.body.motion import load_motion
from mi_msdi.pipeline.generate import GenerateOptions, generate
from mi_msdi.optimise.msdi import MSDIConfig, MSDIOptimizer, MSDIWeights

from conftest import TINY_RUN as TINY

OUTPUTS = [
    "plan.json",
    "plan.png",
    "motion.npz",
    "coarse.npz",
    "view0.mp4",
    "view3.mp4",
    "contact_sheet.png",
    "scene.xml",
    "metrics.json",
    "log.txt",
    "frames/view0/0000.png",
    "assets/table.ply",
]


@pytest.fixture
def run(tiny_run):
    return tiny_run


@pytest.mark.e2e
def test_generate_writes_every_output(run):
    out, metrics = run
    for f in OUTPUTS:
        assert os.path.isfile(os.path.join(out, f)), f
    assert not os.path.exists(out + ".partial")
    m = json.load(open(os.path.join(out, "metrics.json")))
    for k in (
        "pose_variation",
        "trajectory_length",
        "optical_flow",
        "plausibility",
        "plausibility_max",
        "prior_denoising_error",
        "penetration_max_depth",
        "foot_skating",
        "jerk",
        "trajectory_error",
        "planted",
        "steps_per_s",
        "skating_omnicontrol",
        "heading_error_deg",
        "end_error_3d",
        "floor_penetration_max",
        "object_penetration_max",
        "heading_error_all_deg",
        "heading_error_p95_deg",
        "heading_error_end_deg",
        "hip_yaw_step_max_deg",
    ):
        assert k in m and np.isfinite(m[k]), k
    stages = m["stages"]  # every stage of the job in order, with its seconds and its report
    assert list(stages) == [
        "plan",
        "footsteps",
        "coarse",
        "seat_legs (coarse)",
        "save coarse",
        "own feet",
        "msdi",
        "seat_legs",
        "stand_on_support",
        "clear_over",
        "foot_lock",
        "previews",
        "metrics",
    ]
    assert (
        all(s["seconds"] >= 0 for s in stages.values()) and sum(s["seconds"] for s in stages.values()) <= m["seconds"]
    )
    assert stages["footsteps"]["steps"] == m["foot_lock"]["planned_steps"] and stages["msdi"]["iterations"] == 6
    assert stages["foot_lock"]["moved_cm"] == m["passes"]["foot_lock"]
    assert open(os.path.join(out, "log.txt")).read().splitlines()[-2].startswith("time: plan ")
    passes = m["passes"]  # how far each hand-written pass moved the joints: a walk is not seated or put on a top
    assert (
        passes["seat_legs (coarse)"]
        == passes["seat_legs"]
        == passes["stand_on_support"]
        == {"mean_cm": 0.0, "max_cm": 0.0}
    )
    assert 0 < passes["foot_lock"]["mean_cm"] <= passes["foot_lock"]["max_cm"] < 30
    lock = m["foot_lock"]  # the foot-lock pass reports what it changed: contact feet held still
    assert set(lock) >= {"before", "after"} and lock["after"]["planted"] >= lock["before"]["planted"]
    assert lock["after"]["planted"] == m["planted"] and lock["after"]["skating_omnicontrol"] == m["skating_omnicontrol"]
    # (OmniControl's ratio may rise across the lock: feet hovering above 5 cm count as no skating
    # until the lock puts them on the ground)
    h = json.load(open(os.path.join(out, "history.json")))
    legs = [r["leg_grad"] for r in h if "leg_grad" in r]
    assert legs and {"msds", "skate", "heading", "steps"} <= set(legs[0])  # per-term gradient magnitude on the legs
    # the walk follows its footstep plan: steps at the planned cadence, stance feet still
    assert lock["planned_steps"] >= 5 and m["planted"] >= 0.6 and m["skating_omnicontrol"] <= 0.1
    assert 1.2 <= m["steps_per_s"] <= 2.2
    motion = load_motion(os.path.join(out, "motion.npz"))
    assert len(motion) == json.load(open(os.path.join(out, "plan.json")))["frames"]


@pytest.mark.e2e
def test_scene_xml_rerenders_a_frame(run, variant, tmp_path):
    import mitsuba as mi

    out, _ = run
    scene = mi.load_file(os.path.join(out, "scene.xml"), frame=5, spp=1, width=32, height=18)
    img = mi.render(scene)  # RGB by default: plain Mitsuba's write_bitmap takes it as is
    assert np.array(img).shape == (18, 32, 3) and np.isfinite(np.array(img)).all() and np.array(img).mean() > 0.05
    mi.util.write_bitmap(str(tmp_path / "rerender.png"), img, write_async=False)
    assert os.path.getsize(tmp_path / "rerender.png") > 0
    aov = np.array(
        mi.render(mi.load_file(os.path.join(out, "scene.xml"), frame=5, spp=1, width=32, height=18, aovs="true"))
    )
    assert aov.shape == (18, 32, 5) and 0.0 <= aov[..., 3].min() and aov[..., 3].max() <= 1.0


@pytest.mark.e2e
def test_kill_and_resume_gives_the_same_motion(tmp_path, monkeypatch):
    opts = dict(msdi=MSDIConfig(iterations=6, checkpoint_every=3), **TINY)
    full = str(tmp_path / "full")
    generate(GenerateOptions("walk to the table", out=full, **opts), log=lambda m: None)
    part = str(tmp_path / "part")
    real = MSDIOptimizer.run

    def killed(self, X0, checkpoint=None, resume=False, progress=True, stop_after=None):
        real(self, X0, checkpoint=checkpoint, resume=resume, progress=progress, stop_after=3)
        raise KeyboardInterrupt

    monkeypatch.setattr(MSDIOptimizer, "run", killed)
    with pytest.raises(KeyboardInterrupt):
        generate(GenerateOptions("walk to the table", out=part, **opts), log=lambda m: None)
    assert os.path.isfile(os.path.join(part + ".partial", "checkpoint.pt")) and not os.path.exists(part)
    monkeypatch.setattr(MSDIOptimizer, "run", real)
    generate(GenerateOptions("walk to the table", out=part, resume=True, **opts), log=lambda m: None)
    a = load_motion(os.path.join(full, "motion.npz")).X
    b = load_motion(os.path.join(part, "motion.npz")).X
    torch.testing.assert_close(a, b, atol=1e-5, rtol=0)


def test_cli_errors_for_conflicting_flags(tmp_path):
    from mi_msdi.cli import main

    assert main(["generate", "walk", "--prior-only", "--no-msds", "--out", str(tmp_path / "x")]) == 2
    assert main(["generate", "walk", "--object", "table", "--object-mesh", "a.obj", "--out", str(tmp_path / "x")]) == 2
    assert (
        main(["generate", "walk to it", "--object-mesh", str(tmp_path / "missing.obj"), "--out", str(tmp_path / "x")])
        == 2
    )


@pytest.mark.e2e
def test_msds_lowers_the_prior_denoising_error(mannequin):
    """Same coarse (jittered) motion: optimising with MSDS gives a motion the prior denoises
    better than the same optimisation without it (what MSDS optimises, measured apart)."""
    from mi_msdi.metrics.evaluate import prior_denoising_error
    from mi_msdi.optimise.msdi import MSDIProblem
    from mi_msdi.pipeline.eval_prior import corrupt
    from mi_msdi.prior.prior import MotionPrior
    from test_msdi import _through_box

    prior = MotionPrior.load()
    X0, traj, box = _through_box(mannequin, 80)
    X0 = corrupt(X0, "jitter", seed=0)
    res = {}
    for use in (True, False):
        cfg = MSDIConfig(
            iterations=40, lr=0.01, weights=MSDIWeights().without("collision", "contacts", *([] if use else ["msds"]))
        )
        X, _ = MSDIOptimizer(MSDIProblem(mannequin, "a person walks forward", traj, [], prior), cfg).run(
            X0, progress=False
        )
        res[use] = prior_denoising_error(X, mannequin, prior)
    assert res[True] < res[False], res


@pytest.mark.e2e
def test_a_run_repeats_from_its_config_yaml(tmp_path, capsys):
    """config.yaml holds every resolved setting; `generate --config RUN/config.yaml --out NEW`
    gives the same motion bit for bit; options given as well override the file; a bad file or
    key is one line naming it."""
    import yaml

    from mi_msdi.cli import main

    small = ["--res", "16", "--spp", "1", "--count", "300", "--render-every", "1000", "--quiet"]
    a, b, c = (str(tmp_path / n) for n in "abc")
    assert (
        main(
            [
                "generate",
                "walk to the table",
                "--out",
                a,
                "--iterations",
                "3",
                "--no-collision",
                "--msdi.weights.lambda-heading",
                "3.5",
                "--msdi.msds.guidance",
                "2.0",
            ]
            + small
        )
        == 0
    )
    cfg = yaml.safe_load(open(os.path.join(a, "config.yaml")))
    assert cfg["instruction"] == "walk to the table" and cfg["msdi"]["iterations"] == 3
    assert cfg["msdi"]["weights"]["lambda_collision"] == 0 and cfg["msdi"]["weights"]["lambda_heading"] == 3.5
    assert cfg["msdi"]["msds"]["guidance"] == 2.0 and "out" not in cfg and "progress" not in cfg
    assert main(["generate", "--config", os.path.join(a, "config.yaml"), "--out", b, "--quiet"]) == 0
    za, zb = np.load(os.path.join(a, "motion.npz")), np.load(os.path.join(b, "motion.npz"))
    assert all(np.array_equal(za[k], zb[k]) for k in za.files)
    assert open(os.path.join(a, "history.json")).read() == open(os.path.join(b, "history.json")).read()
    assert (
        main(["generate", "--config", os.path.join(a, "config.yaml"), "--out", c, "--iterations", "1", "--quiet"]) == 0
    )
    assert yaml.safe_load(open(os.path.join(c, "config.yaml")))["msdi"]["iterations"] == 1
    capsys.readouterr()
    bad = tmp_path / "bad.yaml"
    bad.write_text("instruction: walk\nmsdi:\n  itterations: 3\n")
    assert main(["generate", "--config", str(bad), "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "msdi.itterations: unknown setting" in err[0] and "bad.yaml" in err[0]
    bad.write_text("instruction: walk\nres: big\n")
    assert main(["generate", "--config", str(bad), "--out", str(tmp_path / "d")]) == 2
    assert "res: expected an integer" in capsys.readouterr().err
    assert main(["generate", "--out", str(tmp_path / "d")]) == 2
    assert "give an instruction" in capsys.readouterr().err


@pytest.mark.e2e
def test_models_kept_between_jobs_do_not_change_the_result(tmp_path):
    """A batch worker keeps the models loaded (load_inputs' cache): a job run after another one
    with the same models gives the motion of a fresh run, bit for bit (the prior is frozen and
    its text encoder loaded at load time, the random stream reseeded after loading)."""
    opts = dict(msdi=MSDIConfig(iterations=2), **TINY)
    fresh = str(tmp_path / "fresh")
    generate(GenerateOptions("walk to the chair", out=fresh, **opts), log=lambda m: None)
    cache: dict = {}
    generate(GenerateOptions("walk to the table", out=str(tmp_path / "first"), **opts), log=lambda m: None, cache=cache)
    kept = str(tmp_path / "kept")
    generate(GenerateOptions("walk to the chair", out=kept, **opts), log=lambda m: None, cache=cache)
    assert any(k[0] == "prior" for k in cache)
    for name in ("motion.npz", "coarse.npz"):
        a, b = np.load(os.path.join(fresh, name)), np.load(os.path.join(kept, name))
        assert all(np.array_equal(a[k], b[k]) for k in a.files), name


@pytest.mark.parametrize("kind", ["box", "platform"])
def test_the_landing_of_a_jump_is_planted_on_the_top(mannequin, kind):
    """ "jump onto the box" (platform) with a body that glides along the planned path (pelvis on the
    plan, feet trailing under it): after the final passes the feet stand still on the top from the
    landing on, no sole goes into it, the pelvis stays at standing height over the flight (the
    platform's arc passes the top's height on the way up: feet put on the top there pulled a
    0.55-m crouch through its front), and the foot lock counts contacts in the landing although
    the footstep plan leaves it free and the optimiser's estimate there is the plan's (none)."""
    from mi_msdi.body.motion import X_from_axis_angle, joint_positions
    from mi_msdi.metrics.evaluate import body_inputs
    from mi_msdi.pipeline.generate import scene_objects
    from mi_msdi.stages.feet import plan_feet
    from mi_msdi.stages.passes import landing_frame, lock_feet, stand_on_support
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription
    from mi_msdi.planning.refine import refine

    objects = scene_objects(GenerateOptions(f"jump onto the {kind}", object=kind))
    scene = SceneDescription.of_body(f"jump onto the {kind}", [ObjectInfo.from_object(o) for o in objects], mannequin)
    traj = refine(make_plan(scene), scene)
    feet = plan_feet(traj, mannequin, objects)
    n = traj.frames
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), np.zeros((n, 3)), np.zeros((n, 63))).float()
    X[:, 3:9] = X_from_axis_angle(
        np.zeros((n, 3)), np.stack([np.zeros(n), traj.heading, np.zeros(n)], 1), np.zeros((n, 63))
    ).float()[:, 3:9]  # facing the path
    Y = stand_on_support(X, mannequin, traj, objects)
    Y, report = lock_feet(Y, mannequin, traj, objects, torch.zeros(n, 4), feet)
    top = objects[0].support_height()
    on_top = np.isclose(traj.pelvis[:, 1], traj.pelvis[-1, 1]) & traj.height_known
    k0 = landing_frame(on_top)
    assert traj.pelvis[k0 - 1, 1] > traj.pelvis[-1, 1] and on_top[k0:].all()  # coming down onto the top
    J = joint_positions(Y, mannequin)
    flight = traj.height_known & (np.arange(n) < k0 - 4)
    assert float((J[flight, 0, 1] - torch.as_tensor(traj.pelvis[flight, 1])).abs().max()) < 0.1  # was 0.8 off
    drift = (J[k0:, [7, 8]][..., [0, 2]] - J[-1, [7, 8]][..., [0, 2]]).norm(dim=-1)
    assert float(drift.max()) < 0.01, float(drift.max())  # planted from the landing on
    V = mannequin.posed_points(*body_inputs(Y[k0:]), torch.arange(len(mannequin.rest_vertices())))
    assert float(V[..., 1].min()) > top - 0.005  # no sole into the top
    assert min(report["contact_frames"]) >= len(Y) - k0 - 1


def test_a_sit_bends_the_legs_and_stands_the_folded_torso_up(mannequin):
    """ "sit on the chair" with a body that glides along the plan folded forward (spine bent 90
    degrees, as the prior's samples sat down on the sofa: head below the pelvis): seated, the
    torso is upright (head over the pelvis), the thighs level, the shins upright with the soles on
    the floor; before the sit-down nothing changes."""
    from mi_msdi.body.motion import X_from_axis_angle, joint_positions
    from mi_msdi.optimise.footlock import ankle_lift
    from mi_msdi.pipeline.generate import scene_objects
    from mi_msdi.stages.passes import seat_legs
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription
    from mi_msdi.planning.refine import refine

    objects = scene_objects(GenerateOptions("sit on the chair", object="chair"))
    scene = SceneDescription.of_body("sit on the chair", [ObjectInfo.from_object(o) for o in objects], mannequin)
    traj = refine(make_plan(scene), scene)
    n = traj.frames
    pose = np.zeros((n, 63))
    pose[:, [6, 15, 24]] = math.radians(30)  # spine1-3 bent forward, 90 degrees in all
    root = np.stack([np.zeros(n), traj.heading, np.zeros(n)], 1)
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), root, pose).float()
    Y = seat_legs(X, mannequin, traj)
    J0, J = joint_positions(X, mannequin), joint_positions(Y, mannequin)
    assert float(J0[-1, 15, 1] - J0[-1, 0, 1]) < 0.3  # folded: the head low over the knees
    head = J[-1, 15] - J[-1, 0]
    assert float(head[1]) > 0.5 and float(head[[0, 2]].norm()) < 0.1  # upright
    lift = ankle_lift(mannequin)
    for h, k, a in ((1, 4, 7), (2, 5, 8)):
        assert abs(float(J[-1, k, 1] - J[-1, h, 1])) < 0.08  # thigh level
        assert float((J[-1, a] - J[-1, k])[[0, 2]].norm()) < 0.08  # shin upright
        assert abs(float(J[-1, a, 1]) - float(lift[a])) < 0.01  # sole on the floor
    first = int(np.argmax(traj.height_known))
    torch.testing.assert_close(Y[:first], X[:first], atol=1e-5, rtol=0)
    # "... sit down, then stand up": the same body, folded as well, ends upright with straight legs
    scene.instruction = "sit on the chair, then stand up"
    traj = refine(make_plan(scene), scene)
    n = traj.frames
    pose = np.zeros((n, 63))
    pose[:, [6, 15, 24]] = math.radians(30)
    root = np.stack([np.zeros(n), traj.heading, np.zeros(n)], 1)
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), root, pose).float()
    J = joint_positions(seat_legs(X, mannequin, traj), mannequin)
    low = int(np.argmin(traj.pelvis[:, 1]))
    assert float(J[low, 4, 1] - J[low, 1, 1]) > -0.08  # seated on the way: thighs level
    head = J[-1, 15] - J[-1, 0]
    assert float(head[1]) > 0.5 and float(head[[0, 2]].norm()) < 0.1  # stood up upright
    assert float((J[-1, 7] - J[-1, 1]).norm()) > 0.95 * float((J0[0, 7] - J0[0, 1]).norm())  # the legs straight again
    from mi_msdi.body.features import heading_angle

    spun = root.copy()  # a sample that turned its back on the plan while standing up (as one spun 360 degrees)
    spun[low + 1 :, 1] += math.pi
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), spun, pose).float()
    theta = heading_angle(joint_positions(seat_legs(X, mannequin, traj), mannequin), sigma=0.0)
    off = (
        torch.remainder(
            theta[low + 1 :] - torch.as_tensor(traj.heading[low + 1 :], dtype=theta.dtype) + math.pi, 2 * math.pi
        )
        - math.pi
    )
    assert float(off.abs().max()) < math.radians(3)  # faces the plan again


def test_a_straight_legged_jump_over_a_box_tucks_its_feet_above_the_top(mannequin):
    """ "jump over the box" with a body gliding along the plan in its rest pose (legs straight, as
    the prior's jumps fly): over the box's footprint the soles are lifted above its top by bending
    the legs; before the run-up and after the landing nothing changes."""
    from mi_msdi.body.motion import X_from_axis_angle, joint_positions
    from mi_msdi.pipeline.generate import scene_objects
    from mi_msdi.stages.passes import clear_over
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription
    from mi_msdi.planning.refine import refine

    objects = scene_objects(GenerateOptions("jump over the box", object="box"))
    scene = SceneDescription.of_body("jump over the box", [ObjectInfo.from_object(o) for o in objects], mannequin)
    traj = refine(make_plan(scene), scene)
    n = traj.frames
    root = np.stack([np.zeros(n), traj.heading, np.zeros(n)], 1)
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), root, np.zeros((n, 63))).float()
    Y = clear_over(X, mannequin, traj, objects)
    lo, hi = objects[0].aabb
    over = np.all((traj.pelvis[:, [0, 2]] >= lo[[0, 2]]) & (traj.pelvis[:, [0, 2]] <= hi[[0, 2]]), axis=1)
    J0, J = joint_positions(X, mannequin), joint_positions(Y, mannequin)
    assert over.any() and float(J0[over][:, [7, 8], 1].min()) < hi[1] - 0.2  # straight legs: through the box
    assert float(J[over][:, [7, 8, 10, 11], 1].min()) > hi[1]  # tucked: ankles and toes above its top
    far = ~np.convolve(over, np.ones(21), mode="same").astype(bool)  # half a second away from it
    torch.testing.assert_close(Y[far], X[far], atol=1e-5, rtol=0)
    onto = SceneDescription.of_body("jump onto the box", scene.objects, mannequin)
    assert clear_over(X, mannequin, refine(make_plan(onto), onto), objects) is X  # only for a jump over


def test_a_body_that_steps_up_stooped_stands_up_on_the_top(mannequin):
    """ "step onto the box" with a body gliding along the plan bent forward 60 degrees at the spine
    (as the prior's step-ups end): from half a second after it reaches the top's height it stands
    upright (head over the pelvis), with its feet on the top; before the step nothing but the
    feet changes."""
    from mi_msdi.body.motion import X_from_axis_angle, joint_positions
    from mi_msdi.metrics.evaluate import body_inputs
    from mi_msdi.pipeline.generate import scene_objects
    from mi_msdi.stages.passes import landing_frame, stand_on_support
    from mi_msdi.planning.llm import make_plan
    from mi_msdi.planning.plan import ObjectInfo, SceneDescription
    from mi_msdi.planning.refine import refine

    objects = scene_objects(GenerateOptions("step onto the box", object="box"))
    scene = SceneDescription.of_body("step onto the box", [ObjectInfo.from_object(o) for o in objects], mannequin)
    traj = refine(make_plan(scene), scene)
    n = traj.frames
    pose = np.zeros((n, 63))
    pose[:, [6, 15, 24]] = math.radians(20)  # spine1-3
    root = np.stack([np.zeros(n), traj.heading, np.zeros(n)], 1)
    X = X_from_axis_angle(traj.pelvis - mannequin.rest_joints()[0].numpy(), root, pose).float()
    Y = stand_on_support(X, mannequin, traj, objects)
    k0 = landing_frame(np.isclose(traj.pelvis[:, 1], traj.pelvis[-1, 1]) & traj.height_known)
    J0, J = joint_positions(X, mannequin), joint_positions(Y, mannequin)
    head = lambda J, k: J[k, 15] - J[k, 0]  # noqa: E731
    assert float(head(J0, -1)[[0, 2]].norm()) > 0.25  # stooped
    assert float(head(J, -1)[[0, 2]].norm()) < 0.05 and k0 + 10 < n  # upright on the top
    V = mannequin.posed_points(*body_inputs(Y[-1:]), torch.arange(len(mannequin.rest_vertices())))
    assert abs(float(V[..., 1].min()) - objects[0].support_height()) < 0.01  # soles on the top
    torch.testing.assert_close(J[: k0 - 4, :4], J0[: k0 - 4, :4], atol=1e-5, rtol=0)  # pelvis, hips, spine1
