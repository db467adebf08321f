"""The suite's tables (mi_msdi.pipeline.suite.write_tables)."""

import numpy as np
import pytest

from mi_msdi.pipeline.suite import CONTACT, METRICS, PASSES, write_tables


def _row(prompt, variant, **values):
    row = {"prompt": prompt, "variant": variant, **{k: 0.0 for k in METRICS}, **{k: np.nan for k in CONTACT}}
    row.update(values)
    return row


def test_per_prompt_verdicts_count_differences_below_the_metrics_resolution_as_the_same(tmp_path):
    rows = [
        _row("a", "MSDI", object_penetration_max=3e-4, planted=0.9, skating_omnicontrol=0.01),
        _row("a", "prior-only", object_penetration_max=0.0, planted=0.7, skating_omnicontrol=0.05),
        _row("b", "MSDI", object_penetration_max=0.02, planted=0.5, skating_omnicontrol=0.0),
        _row("b", "prior-only", object_penetration_max=0.01, planted=0.5 + 1e-3, skating_omnicontrol=0.003),
    ]
    write_tables(str(tmp_path), rows)
    lines = {}  # the first row of each prompt: the verdicts (the second: how far the passes moved it)
    for ln in (tmp_path / "suite.md").read_text().splitlines():
        if ln.startswith("| a ") or ln.startswith("| b "):
            lines.setdefault(ln.split("|")[1].strip(), ln)
    a = [c.strip().split()[-1] for c in lines["a"].split("|")[2:5]]
    b = [c.strip().split()[-1] for c in lines["b"].split("|")[2:5]]
    assert a == ["better", "better", "same"]  # 0.3 mm of penetration against none: the same
    assert b == ["same", "same", "worse"]  # skating 0.003 apart and planted 0.001: the same; 1 cm deeper: worse


def test_the_passes_table_says_how_far_each_pass_moved_the_msdi_run(tmp_path):
    moved = {
        f"moved {p} {k}": v
        for p, (mean, mx) in zip(PASSES, [(0.0, 0.0), (1.25, 9.5), (0.0, 0.0), (1.1, 47.3), (0.4, 3.0)])
        for k, v in (("mean_cm", mean), ("max_cm", mx))
    }
    write_tables(str(tmp_path), [_row("a", "MSDI", **moved), _row("a", "prior-only")])
    rows = [ln for ln in (tmp_path / "suite.md").read_text().splitlines() if ln.startswith("| a ")]
    assert "| a | 0.0 / 0.0 | 1.2 / 9.5 | 0.0 / 0.0 | 1.1 / 47.3 | 0.4 / 3.0 |" in rows
    assert "moved seat_legs max_cm" in (tmp_path / "suite.csv").read_text().splitlines()[0]


def test_the_plan_table_says_whether_what_the_plan_asked_for_happened(tmp_path):
    from mi_msdi.pipeline.suite import PLAN_KEYS

    assert (
        PLAN_KEYS[:2] == ["plan cruise_speed_planned", "plan cruise_speed_done"]
        and "plan turn_planned_deg" in PLAN_KEYS
    )
    plan = {k: 0.0 for k in PLAN_KEYS} | {
        "plan cruise_speed_planned": 0.7,
        "plan cruise_speed_done": 0.66,
        "plan pelvis_drop": 0.3,
    }
    write_tables(str(tmp_path), [_row("walk slowly", "MSDI", **plan), _row("walk slowly", "prior-only")])
    md = (tmp_path / "suite.md").read_text()
    assert (
        "| walk slowly | 0.70 / 0.66 | 0.00 / 0.00 | 0.00 / 0.00 | 0.00 / 0.00 | 0.00 / 0.00 | 0.30 | 0.00 | 0.00 | 0.00 |"
        in md
    )
    assert "plan pelvis_drop" in (tmp_path / "suite.csv").read_text().splitlines()[0]


def test_the_suite_runs_the_chosen_variants_in_their_order_and_refuses_unknown_ones():
    from mi_msdi.pipeline.suite import VARIANTS, SuiteOptions

    assert list(SuiteOptions().chosen()) == list(VARIANTS)  # all by default
    assert list(SuiteOptions(variants="prior-only,MSDI").chosen()) == ["prior-only", "MSDI"]
    with pytest.raises(ValueError, match="--variants 'MSDI,msdi'"):
        SuiteOptions(variants="MSDI,msdi")


def test_the_stage_table_gives_each_stage_of_a_staged_plan_its_own_row(tmp_path):
    """metrics.json "plan_stages" of the MSDI run: one row per stage with its prompt, frames and
    figures; a run of one prompt adds none (and no table when no run has stages)."""
    stages = [
        {
            "prompt": "a person walks forward",
            "first_frame": 0,
            "last_frame": 159,
            "cruise_speed_planned": 0.9,
            "cruise_speed_done": 0.95,
            "pelvis_drop": 0.05,
        },
        {
            "prompt": "a person sits down on a chair",
            "first_frame": 160,
            "last_frame": 214,
            "pelvis_drop": 0.31,
            "pelvis_low_s": 1.75,
        },
    ]
    write_tables(
        str(tmp_path),
        [_row("sit", "MSDI", stages=stages), _row("sit", "prior-only", stages=stages), _row("walk", "MSDI", stages=[])],
    )
    md = (tmp_path / "suite.md").read_text()
    rows = [ln for ln in md.splitlines() if ln.startswith("| sit | a person")]
    assert len(rows) == 2 and "| sit | a person walks forward | 0–159 | 0.90 / 0.95 |" in rows[0]
    assert rows[1].endswith("| 0.31 | 1.75 |  |  |"), rows[1]
    write_tables(str(tmp_path), [_row("walk", "MSDI", stages=[]), _row("walk", "prior-only")])
    assert "Each stage of a plan of stages" not in (tmp_path / "suite.md").read_text()


class _Space:
    """A stand-in for eval_prior.FeatureSpace: a motion's rows are its first 3 channels; the
    held-out captures of an activity are N(mean of the activity, 1) rows."""

    def __init__(self, rng):
        self.rng, self.means = rng, {"walk": 0.0, "sit": 3.0}

    def of(self, X, lengths):
        return X[0, : lengths[0], :3].numpy().astype(float)

    def held_out(self, act):
        return np.arange(8) + (100 if act == "sit" else 0)

    def corpus_rows(self, idx):
        mean = 3.0 if idx[0] >= 100 else 0.0
        return mean + np.random.default_rng(int(idx[0])).standard_normal((400, 3))


def _run(tmp_path, name, rows, prompt="a person walks forward"):
    import json

    folder = tmp_path / name
    folder.mkdir()
    X = np.zeros((len(rows), 135), np.float32)
    X[:, :3] = rows
    np.savez(folder / "motion.npz", X=X)
    (folder / "plan.json").write_text(json.dumps({"plan": {"motion_prompt": prompt}}))
    return str(folder)


def test_prompt_distances_pool_the_seeds_per_stage_activity_and_rank_closer_motion_lower(tmp_path):
    from mi_msdi.pipeline.suite import prompt_distances

    rng = np.random.default_rng(0)
    rows = []
    for seed in range(4):  # "MSDI" walks as the captures do; "prior-only" walks 1.5 off in one channel
        real = rng.standard_normal((60, 3))
        off = real + np.array([1.5, 0.0, 0.0])
        sit = np.r_[rng.standard_normal((30, 3)), 3.0 + rng.standard_normal((30, 3))]  # a walk, then a sit
        stages = [
            {"prompt": "a person walks forward", "first_frame": 0, "last_frame": 29},
            {"prompt": "a person sits down on a chair", "first_frame": 30, "last_frame": 59},
        ]
        rows += [
            {"prompt": "walk", "variant": "MSDI", "run": _run(tmp_path, f"m{seed}", real), "stages": []},
            {"prompt": "walk", "variant": "prior-only", "run": _run(tmp_path, f"p{seed}", off), "stages": []},
            {"prompt": "sit", "variant": "MSDI", "run": _run(tmp_path, f"s{seed}", sit), "stages": stages},
            {
                "prompt": "sit",
                "variant": "prior-only",
                "run": _run(tmp_path, f"t{seed}", sit[::-1].copy()),
                "stages": stages,
            },
        ]
    both = prompt_distances(_Space(rng), rows, views={"all": None, "rest": np.array([False, True, True])})
    d, rest = both["all"], both["rest"]  # the second without the shifted column
    assert d == prompt_distances(_Space(np.random.default_rng(0)), rows)["all"]  # a view alone: the same
    (msdi, msdi_sd), (prior, prior_sd) = d[("walk", "MSDI")], d[("walk", "prior-only")]
    assert msdi < 0.3 and prior == pytest.approx(1.5**2, abs=0.5) and 0 < msdi_sd < 0.3 and 0 < prior_sd < 0.5
    # each stage against its own activity's captures: the sit in its frames is close, reversed it is far
    assert d[("sit", "MSDI")][0] < 0.5 < 5.0 < d[("sit", "prior-only")][0]
    assert rest[("walk", "MSDI")][0] < 0.3 and rest[("walk", "prior-only")][0] < 0.3
    one = [r for r in rows if r["run"].endswith(("m0", "p0"))]  # one seed: no spread to compare with
    assert prompt_distances(_Space(rng), one) == {"all": {}}


def test_the_frechet_distance_counts_as_better_only_beyond_the_seeds_spread(tmp_path):
    rows = [_row(p, v, seed=s) for p in ("a", "b") for v in ("MSDI", "prior-only") for s in (0, 1)]
    distances = {
        "all": {
            ("a", "MSDI"): (1.0, 0.1),
            ("a", "prior-only"): (2.0, 0.1),
            ("b", "MSDI"): (1.0, 0.5),
            ("b", "prior-only"): (1.2, 0.5),
        },
        "no rotations": {("a", "MSDI"): (3.0, 0.1), ("a", "prior-only"): (1.0, 0.1)},
    }
    write_tables(str(tmp_path), rows, distances)
    md = (tmp_path / "suite.md").read_text()
    a = next(ln for ln in md.splitlines() if ln.startswith("| a |"))
    b = next(ln for ln in md.splitlines() if ln.startswith("| b |"))
    assert "1.0 ± 0.1 / 2.0 ± 0.1 better" in a and a.rstrip().endswith("| Fréchet distance (all) |")
    assert "3.0 ± 0.1 / 1.0 ± 0.1 worse" in a and "Fréchet distance (no rotations) MSDI / prior-only" in md
    assert "1.0 ± 0.5 / 1.2 ± 0.5 same" in b and b.rstrip().endswith("|  |")
    assert "the mean over 2 seed(s)" in md and "better than prior-only on at least one of these in 1 of 2 prompts" in md


def test_tables_only_tabulates_the_runs_already_there_and_runs_nothing(tmp_path, capsys):
    import json

    from mi_msdi.errors import UserError
    from mi_msdi.pipeline.suite import SuiteOptions, run_suite

    out = tmp_path / "suite"
    (out / "00-MSDI").mkdir(parents=True)
    (out / "00-MSDI" / "metrics.json").write_text(json.dumps({"planted": 0.9, "skating_omnicontrol": 0.01}))
    so = SuiteOptions(out=str(out), tables_only=True)
    variants = {"MSDI": {}, "prior-only": {"prior_only": True}}
    rows = run_suite(
        so.out, so.base(), prompts=[("walk to the box", "box")], variants=variants, tables_only=True, log=print
    )
    assert [r["planted"] for r in rows][0] == 0.9 and not rows[1]["ok"]  # prior-only's folder is missing
    assert "walk to the box" in (out / "suite.md").read_text() and "failed" in capsys.readouterr().out
    with pytest.raises(UserError, match="no suite runs to tabulate"):
        SuiteOptions(out=str(tmp_path / "none"), tables_only=True)


def test_a_chosen_set_of_prompts_keeps_each_prompts_number_in_its_folder():
    from mi_msdi.errors import UserError
    from mi_msdi.pipeline.suite import PROMPTS, SuiteOptions, suite_jobs

    so = SuiteOptions(prompts="16,18", iterations=3)
    assert so.numbers() == [16, 18] and SuiteOptions().numbers() == list(range(len(PROMPTS)))
    jobs = suite_jobs("/tmp/s", so.base(), [PROMPTS[i] for i in so.numbers()], {"MSDI": {}}, 2, so.numbers())
    assert [j.id for j in jobs] == ["16-MSDI", "16-MSDI-s1", "18-MSDI", "18-MSDI-s1"]
    assert jobs[2].options.instruction == PROMPTS[18][0] and jobs[1].options.msdi.seed == 1
    for bad in ("19", "a", "1,,2"):
        with pytest.raises(UserError, match="--prompts"):
            SuiteOptions(prompts=bad)
