"""Plans of stages: each stage's own prompt, the windows the prior samples them in, the blend across
their seams, and the planners that write them."""

import numpy as np
import pytest
import torch

from mi_msdi.planning.plan import PlanError, SceneDescription, parse_plan
from mi_msdi.prior.stages import StagedDenoiser, blend_weights, stage_windows


@pytest.mark.parametrize(
    "starts,frames,max_len",
    [([0, 120], 205, 196), ([0, 120, 205], 245, 196), ([0, 18], 61, 196), ([0, 300, 420], 600, 196), ([0, 5], 12, 20)],
)
def test_stage_windows_cover_the_motion_in_pieces_the_prior_can_take(starts, frames, max_len):
    windows, margin = stage_windows(starts, frames, max_len)
    covered = np.zeros(frames, bool)
    for w in windows:
        assert 0 <= w.start < w.stop <= frames and w.stop - w.start <= max_len
        assert w.stop - w.start >= min(40, max_len, frames)
        covered[w.start : w.stop] = True
    assert covered.all()
    ends = starts[1:] + [frames]
    for k, (a, b) in enumerate(zip(starts, ends)):  # every frame of a stage lies in a window of that stage
        mine = np.zeros(frames, bool)
        for w in windows:
            if w.stage == k:
                mine[w.start : w.stop] = True
        assert mine[a:b].all()
    assert [w.stage for w in windows] == sorted(w.stage for w in windows)
    weights = blend_weights(windows, frames, margin)
    assert torch.allclose(weights.sum(0), torch.ones(frames))
    assert (weights >= 0).all()


def test_stage_windows_refuse_starts_that_are_not_a_partition():
    for starts in ([5, 20], [0, 20, 20], [0, 300]):
        with pytest.raises(ValueError, match="stage starts"):
            stage_windows(starts, 100, 196)


def test_each_stage_is_denoised_with_its_own_text_and_the_seams_are_blended():
    """A fake network that predicts its text's value everywhere: the staged prediction is each
    stage's value well inside it and moves between them across the seam in steps no larger than
    the difference / (margin + 1)."""
    frames, starts = 150, [0, 70, 110]
    windows, margin = stage_windows(starts, frames, 196)
    values = [torch.full((1, 1), v) for v in (0.0, 3.0, -1.0)]
    calls = []

    def net_for(a, b):
        def net(x, t, text=None, uncond=None):
            calls.append((a, b, float(text[0, 0])))
            return text[:, None, :].expand(x.shape[0], x.shape[1], x.shape[2]).clone()

        return net

    staged = StagedDenoiser(net_for, windows, values, frames, guidance=1.0, margin=margin)
    out = staged(torch.zeros(1, frames, 1), torch.tensor([500]))[0, :, 0]
    assert {(c[0], c[1]) for c in calls} == {(w.start, w.stop) for w in windows}
    assert out[: 70 - margin].eq(0.0).all() and out[70 + margin : 110 - margin].eq(3.0).all()
    assert out[110 + margin :].eq(-1.0).all()
    jumps = out.diff().abs()
    assert jumps.max() <= 4.0 / (margin + 1) + 1e-5  # the largest change (3 -> -1) spread over the seam


def test_staged_sampling_runs_and_differs_from_one_text(tiny_prior):
    prior = tiny_prior[0]
    one = prior.sample_features("a person walks forward", frames=20, steps=4)
    two = prior.sample_features(
        "a person walks forward",
        frames=20,
        steps=4,
        stages=[(0, "a person walks forward"), (10, "a person stands still")],
    )
    assert two.shape == one.shape and torch.isfinite(two).all() and not torch.equal(one, two)
    same = prior.sample_features("a person walks forward", frames=20, steps=4, stages=[(0, "a person walks forward")])
    assert torch.equal(one, same)  # a single stage is the plain sample
    long = prior.sample_features(
        "a person walks forward",
        frames=3 * prior.max_len,
        steps=4,
        stages=[(0, "a person walks forward"), (45, "a person stands still")],
    )
    assert long.shape == (1, 3 * prior.max_len, one.shape[-1]) and torch.isfinite(long).all()  # windows <= max_len


# ---------------------------------------------------------------------------------------------
# planners
# ---------------------------------------------------------------------------------------------


def _scene(kind: str, instruction: str) -> SceneDescription:
    from mi_msdi.assets.objects import procedural_object
    from mi_msdi.planning.plan import ObjectInfo

    obj = procedural_object(kind, position=(0.0, 0.0, 2.5))
    return SceneDescription(instruction, (0.0, 0.0), 0.0, [ObjectInfo.from_object(obj)])


def _plan(kind: str, instruction: str):
    from mi_msdi.planning.builtin import plan_builtin
    from mi_msdi.planning.refine import refine

    scene = _scene(kind, instruction)
    plan = plan_builtin(scene)
    return plan, refine(plan, scene)


def test_sit_stages_start_where_the_walk_the_sit_and_the_stand_up_happen():
    """The built-in planner stages a sit (walk, sit) and keeps one prompt for a sit that stands up
    again; a plan that gives the three stages (as an LLM may) gets each at its phase."""
    from mi_msdi.planning.plan import Stage
    from mi_msdi.planning.refine import SIT_FRAMES, SIT_HOLD_FRAMES, SIT_TURN_FRAMES, STAND_HOLD_FRAMES, STAND_UP_FRAMES
    from mi_msdi.planning.refine import refine

    plan, traj = _plan("chair", "walk to the chair and sit on it")
    assert [p for _, p in traj.stages] == ["a person walks forward", "a person sits down on a chair"]
    instruction = "walk to the chair, sit down, then stand up"
    plan, traj = _plan("chair", instruction)
    assert plan.stand_up and plan.stages == [] and traj.stages == []
    plan.stages = [
        Stage("move", "a person walks forward"),
        Stage("sit", "a person sits down on a chair"),
        Stage("stand_up", "a person stands up from a chair"),
    ]
    traj = refine(plan, _scene("chair", instruction))
    (k0, walk), (k1, sit), (k2, stand) = traj.stages
    assert (k0, walk, sit, stand) == (
        0,
        "a person walks forward",
        "a person sits down on a chair",
        "a person stands up from a chair",
    )
    n = traj.frames
    assert k2 == n - STAND_UP_FRAMES - STAND_HOLD_FRAMES and k1 == k2 - SIT_HOLD_FRAMES - SIT_FRAMES
    speed = np.linalg.norm(np.diff(traj.pelvis[:, [0, 2]], axis=0), axis=1) * traj.fps
    turn = k1 - SIT_TURN_FRAMES  # walked, then turned on the spot (the walk's stage), then sits
    assert speed[turn : k1 - 1].max() < 0.05 < 0.3 < speed[: turn - 20].max()
    assert abs(traj.heading[k1] - traj.heading[turn] - np.pi) < 0.05 and abs(traj.heading[-1] - traj.heading[k1]) < 1e-6
    y = traj.pelvis[:, 1]
    assert y[k1] - y[k2] > 0.3 and y[-1] - y[k2] > 0.3  # down in the sit stage, up in the stand-up stage


def test_stage_prompts_keep_the_manner_and_a_turn_gets_its_own_stage():
    from mi_msdi.planning.refine import TURN_HOLD_FRAMES

    plan, traj = _plan("chair", "walk slowly backwards to the chair and sit on it")
    assert (
        traj.stages[0][1] == "a person walks slowly backwards" and traj.stages[1][1] == "a person sits down on a chair"
    )
    plan, traj = _plan("table", "walk to the table and turn around")
    assert [p for _, p in traj.stages] == ["a person walks forward and stops", "a person turns around in place"]
    assert traj.stages[1][0] == traj.frames - 32 - TURN_HOLD_FRAMES  # the 1.6-s turn at the end, then 1 s standing
    plan, traj = _plan("box", "jump onto the box")
    assert [s.action for s in plan.stages] == ["move", "jump"]
    assert 0 < traj.stages[1][0] < int(np.argmax(traj.height_known))
    plan, traj = _plan("table", "walk slowly to the table")
    assert plan.stages == [] and traj.stages == []  # one activity: one prompt


def test_llm_plans_may_give_stages_and_they_are_validated():
    scene = _scene("chair", "walk to the chair and sit on it")
    base = {
        "waypoints": [{"t": 0, "x": 0, "z": 0}, {"t": 3, "x": 0, "z": 2.0}],
        "motion_prompt": "a person sits down",
        "gait": "sit",
        "contacts": [{"kind": "pelvis_on_seat", "t": 3, "object": scene.objects[0].name}],
    }
    ok = parse_plan(
        {
            **base,
            "stages": [
                {"action": "move", "prompt": "a person walks forward"},
                {"action": "sit", "prompt": "a person sits down on a chair"},
            ],
        },
        scene,
    )
    assert [s.action for s in ok.stages] == ["move", "sit"]
    from mi_msdi.planning.refine import refine

    traj = refine(ok, scene)  # the trajectory places them: the walk from 0, the sit after the turn
    assert [p for _, p in traj.stages] == ["a person walks forward", "a person sits down on a chair"]
    assert 0 < traj.stages[1][0] < traj.frames
    bad = [
        ([{"action": "fly", "prompt": "x"}], "not one of"),
        ([{"action": "sit", "prompt": "a"}, {"action": "move", "prompt": "b"}], "in the order"),
        ([{"action": "move", "prompt": "a"}, {"action": "stand_up", "prompt": "b"}], "does not occur"),
        ([{"action": "jump", "prompt": "a"}], "does not occur"),
        ([{"action": "move", "prompt": ""}], "non-empty"),
        ([{"action": "move"}], "action and prompt"),
        ("move", "must be a list"),
    ]
    for stages, msg in bad:
        with pytest.raises(PlanError, match=msg):
            parse_plan({**base, "stages": stages}, scene)
