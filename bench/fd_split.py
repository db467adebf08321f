"""Where a suite prompt's Fréchet distance lies: the distance of MSDI's and prior-only's runs (every
seed pooled, per stage activity, as ``suite.prompt_distances``) over each channel group of the 263-d
features and over each joint's rotation channels, side by side.

    .venv/bin/python bench/fd_split.py SUITE_DIR PROMPT_INDEX [--seeds 4] [--corpus data/corpus.npz]

SUITE_DIR is an ``eval --suite --seeds K`` folder (runs ``NN-MSDI``, ``NN-MSDI-s1``, ...).
"""

from __future__ import annotations

import argparse
import json
import os


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("suite")
    ap.add_argument("prompt", type=int)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--corpus", default="data/corpus.npz")
    a = ap.parse_args(argv)

    import numpy as np

    from mi_msdi.body import features as F
    from mi_msdi.body.models import BODY_JOINT_NAMES as JOINT_NAMES
    from mi_msdi.pipeline import suite as S
    from mi_msdi.pipeline.eval_prior import FeatureSpace
    from mi_msdi.prior.load import load_prior

    space = FeatureSpace(load_prior(), a.corpus)
    ch = np.flatnonzero(space.live)
    within = lambda sl: (ch >= sl.start) & (ch < sl.stop)  # noqa: E731
    groups = {
        "root": within(F.ROOT),
        "joint positions": within(F.RIC),
        "rotations": within(F.ROT),
        "velocities": within(F.LOCAL_VEL),
        "foot contacts": within(F.CONTACTS),
    }
    joints = {JOINT_NAMES[j + 1]: within(slice(F.ROT.start + 6 * j, F.ROT.start + 6 * j + 6)) for j in range(21)}
    rows = []
    for v in ("MSDI", "prior-only"):
        for s in range(a.seeds):
            run = os.path.join(a.suite, f"{a.prompt:02d}-{v}" + (f"-s{s}" if s else ""))
            with open(os.path.join(run, "metrics.json")) as f:
                stages = json.load(f).get("plan_stages", [])
            rows.append({"prompt": S.PROMPTS[a.prompt][0], "variant": v, "run": run, "stages": stages})

    def split(columns):  # every run's features read once for all the column sets
        d = S.prompt_distances(space, rows, views={name: sel for name, sel in columns.items() if sel.any()})
        return {name: [got[(S.PROMPTS[a.prompt][0], v)] for v in ("MSDI", "prior-only")] for name, got in d.items()}

    print(f"{S.PROMPTS[a.prompt][0]!r}, {a.seeds} seeds")
    print("| channels | MSDI | prior-only |")
    print("|---|---:|---:|")
    for name, (m, p) in split(groups).items():
        print(f"| {name} | {m[0]:.1f} ± {m[1]:.1f} | {p[0]:.1f} ± {p[1]:.1f} |")
    print("\n| rotation of | MSDI | prior-only |")
    print("|---|---:|---:|")
    per = split(joints)
    for name, (m, p) in sorted(per.items(), key=lambda kv: kv[1][0][0] - kv[1][1][0])[:8]:
        print(f"| {name} | {m[0]:.1f} | {p[0]:.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
