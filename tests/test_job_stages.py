"""The job's motion stages (mi_msdi.stages.job): which stages a run's options give, and the
runner's contract (order, timing, reports, a non-finite motion stopped at the stage that made it)."""

from dataclasses import dataclass

import pytest
import torch

from mi_msdi.pipeline.generate import GenerateOptions, motion_stages
from mi_msdi.stages.job import MotionJob, Pass, run_stages


def _names(o, **kw):
    return [s.name for s in motion_stages(o, **kw)]


def test_the_options_choose_the_stages(tmp_path):
    full = [
        "footsteps",
        "coarse",
        "seat_legs (coarse)",
        "own feet",
        "msdi",
        "seat_legs",
        "stand_on_support",
        "clear_over",
        "foot_lock",
    ]
    assert _names(GenerateOptions("walk")) == full  # no folder: nothing saved
    coarse = str(tmp_path / "coarse.npz")
    assert _names(GenerateOptions("walk"), coarse=coarse) == full[:3] + ["save coarse"] + full[3:]
    assert _names(GenerateOptions("walk", prior_only=True)) == [n for n in full if n not in ("own feet", "msdi")]
    assert _names(GenerateOptions("walk", footsteps=False))[0] == "coarse"
    assert _names(GenerateOptions("walk", foot_lock=False))[-1] == "clear_over"
    # resuming: the saved coarse motion replaces sampling (and its seat pass, already applied) when it exists
    assert _names(GenerateOptions("walk", resume=True), coarse=coarse)[:2] == ["footsteps", "coarse"]
    open(coarse, "wb").close()
    assert _names(GenerateOptions("walk", resume=True), coarse=coarse)[:3] == [
        "footsteps",
        "coarse (resumed)",
        "own feet",
    ]
    msdi = next(s for s in motion_stages(GenerateOptions("walk", resume=True), checkpoint="ck.pt") if s.name == "msdi")
    assert msdi.checkpoint == "ck.pt" and msdi.resume


@dataclass(frozen=True)
class _Shift(Pass):
    by: float = 0.0
    name: str = "shift"

    def apply(self, job):  # the whole body moved by ``by`` metres along every axis
        return torch.cat([job.X[:, :3] + self.by, job.X[:, 3:]], 1)


def test_run_stages_times_and_files_every_report_and_stops_at_a_non_finite_motion(mannequin):
    X = torch.zeros(4, 135)
    X[:, 3] = X[:, 7] = 1.0  # identity 6D rotations of the root...
    X[:, 9::6] = X[:, 13::6] = 1.0  # ...and of every joint
    job = run_stages(MotionJob(mannequin, [], None, None, X=X.clone()), [_Shift("up", 0.01), _Shift("still", 0.0)])
    assert list(job.reports) == list(job.seconds) == ["up", "still"]
    assert all(s >= 0 for s in job.seconds.values())
    assert job.passes()["up"]["max_cm"] == pytest.approx(3**0.5, abs=1e-4)  # every joint moved sqrt(3) cm
    assert job.passes()["still"] == {"mean_cm": 0.0, "max_cm": 0.0}
    with pytest.raises(ValueError, match="two stages named 'up'"):
        run_stages(MotionJob(mannequin, [], None, None, X=X.clone()), [_Shift("up"), _Shift("up")])
    with pytest.raises(RuntimeError, match="stage 'bad' produced a non-finite motion"):
        run_stages(MotionJob(mannequin, [], None, None, X=X.clone()), [_Shift("ok"), _Shift("bad", float("nan"))])
