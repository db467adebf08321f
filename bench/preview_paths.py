"""Preview rendering through the torch bridge against a primal-only path, side by side in one
process: images per second and the largest pixel difference.

    .venv/bin/python bench/preview_paths.py RUN [--every 10] [--view 0]

RUN is a ``generate`` run folder (its motion.npz and objects as ``generate`` builds them for the
run's config.yaml). Paths: the bridge as the previews use it (``GaussianRenderer.render`` under
``no_grad``: a Dr.Jit custom op, parameters as AD leaves) and a primal-only call (parameters set
without AD leaves, ``integrator.render`` directly).
"""

from __future__ import annotations

import argparse
import os
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--view", type=int, default=0)
    a = ap.parse_args(argv)

    import mitsuba as mi
    import numpy as np
    import torch

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
    from mi_msdi.body.motion import load_motion
    from mi_msdi.config import load_yaml
    from mi_msdi.pipeline.generate import GenerateOptions, load_inputs, scene_objects
    from mi_msdi.render.cameras import film_size
    from mi_msdi.render.scene import SceneSpec, build_renderer

    o = load_yaml(GenerateOptions, os.path.join(a.run, "config.yaml"))
    body, objects, _, human, _ = load_inputs(o)
    X = load_motion(os.path.join(a.run, "motion.npz")).X
    frames = list(range(0, len(X), a.every))
    with torch.no_grad():
        means, quats, scales = human.pose(X[frames])
    width, height = film_size(o.res, o.aspect)
    spec = SceneSpec(human.posed_cloud(X[0]).detach(), scene_objects(o), width=width, height=height, spp=o.spp)
    R = build_renderer(spec, os.path.join(a.run, "assets"), frame_points=means.reshape(-1, 3)[::50].numpy())
    sensor = R.scene.sensors()[a.view]

    def bridge(inp, f):
        return R.render(inp, sensor=a.view, seed=f).numpy()

    def primal(inp, f):
        for k, v in inp.items():
            R.params[k] = R._to_param_type(k, mi.TensorXf(v.numpy()))
        R.params.update()
        return np.array(R.integrator.render(R.scene, sensor=sensor, seed=f, spp=R.spp))

    def timed(fn):
        imgs, t0 = [], time.perf_counter()
        for k, f in enumerate(frames):
            inp = R.cloud_inputs("human", means=means[k], quats=quats[k], scales=scales[k])
            with torch.no_grad():
                imgs.append(fn(inp, f))
        return imgs, len(frames) / (time.perf_counter() - t0)

    timed(bridge)  # warm-up: kernels compiled
    base, rate = timed(bridge)
    rows = [("bridge (the previews' path)", rate, 0.0)]
    timed(primal)
    imgs, r = timed(primal)
    rows.append(("primal only", r, max(float(np.abs(x - y).max()) for x, y in zip(base, imgs))))
    print(f"{len(frames)} frames of {a.run}, view {a.view}, {width}x{height}, {R.spp} spp")
    print("| path | images/s | ratio | max pixel difference |")
    print("|---|---:|---:|---:|")
    for name, r, d in rows:
        print(f"| {name} | {r:.2f} | {r / rows[0][1]:.2f} | {d:.3g} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
