"""The suite's tables (mi_msdi.pipeline.suite.write_tables)."""

import numpy as np

from mi_msdi.pipeline.suite import CONTACT, METRICS, write_tables


def _row(prompt, variant, **values):
    row = {"prompt": prompt, "variant": variant, **{k: 0.0 for k in METRICS}, **{k: np.nan for k in CONTACT}}
    row.update(values)
    return row


def test_per_prompt_verdicts_count_differences_below_the_metrics_resolution_as_the_same(tmp_path):
    rows = [_row("a", "MSDI", object_penetration_max=3e-4, planted=0.9, skating_omnicontrol=0.01),
            _row("a", "prior-only", object_penetration_max=0.0, planted=0.7, skating_omnicontrol=0.05),
            _row("b", "MSDI", object_penetration_max=0.02, planted=0.5, skating_omnicontrol=0.0),
            _row("b", "prior-only", object_penetration_max=0.01, planted=0.5 + 1e-3, skating_omnicontrol=0.003)]
    write_tables(str(tmp_path), rows)
    lines = {ln.split("|")[1].strip(): ln for ln in (tmp_path / "suite.md").read_text().splitlines()
             if ln.startswith("| a ") or ln.startswith("| b ")}
    a = [c.strip().split()[-1] for c in lines["a"].split("|")[2:5]]
    b = [c.strip().split()[-1] for c in lines["b"].split("|")[2:5]]
    assert a == ["better", "better", "same"]  # 0.3 mm of penetration against none: the same
    assert b == ["same", "same", "worse"]  # skating 0.003 apart and planted 0.001: the same; 1 cm deeper: worse
