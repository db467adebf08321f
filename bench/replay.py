"""gaussian_rf's backward pass with its adjoint replaying the primal pass's hit record against one
that walks the BVH again (no record allowed: ``HIT_RECORD_LIMIT`` 0), side by side in one process,
on bench/render.py's clouds at 256x256, 4 spp.

    .venv/bin/python bench/replay.py
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import drjit as dr  # noqa: E402
import mitsuba as mi  # noqa: E402

import mi_msdi  # noqa: E402

mi_msdi.init()
import mi_msdi.plugins.gaussian_rf as rf  # noqa: E402
from render import scene_for, timed_round_robin  # noqa: E402

limit = rf.HIT_RECORD_LIMIT
for n in (50000, 200000):
    scene = scene_for(n, 256, exact=True)
    params = mi.traverse(scene)
    keys = [k for k in params.keys() if k.endswith(("sh_coeffs", "gaussians", "opacities"))]
    integ = mi.load_dict({"type": "gaussian_rf"})

    def back(lim):
        def run():
            rf.HIT_RECORD_LIMIT = lim
            for k in keys:
                dr.enable_grad(params[k])
            integ.render_backward(scene, params, dr.ones(mi.TensorXf, (256, 256, 3)), seed=0, spp=4)
            g = [dr.grad(params[k]) for k in keys]
            for k in keys:
                dr.disable_grad(params[k])
            return g

        return run

    t, outs = timed_round_robin(
        {"replay": back(limit), "walk": back(0), "render": lambda: integ.render(scene, seed=0, spp=4)}, 3
    )
    d = max(
        float(dr.max(dr.abs(a - b))[0]) / max(float(dr.max(dr.abs(b))[0]), 1e-12)
        for a, b in zip(outs["replay"], outs["walk"])
    )
    print(
        f"{n} Gaussians, 256^2, 4 spp: render {t['render']:.3f} s, backward replaying {t['replay']:.3f} s, walking {t['walk']:.3f} s, walk/replay {t['walk'] / t['replay']:.2f}, max rel grad diff {d:.2e}",
        flush=True,
    )
