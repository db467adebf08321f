"""Preview rendering: the bridge one view at a time (the previews' path before the twenty-seventh
session) against ``GaussianRenderer.render_views`` (every view of a frame after one scene
update, no custom op or AD leaves), side by side in one process: images per second, the ratio
and the largest pixel difference; then where a frame's time goes (the scene update against the
renders of its views).

    .venv/bin/python bench/preview_paths.py RUN [--every 10] [--views 4]

RUN is a ``generate`` run folder (its motion.npz and objects as ``generate`` builds them for the
run's config.yaml).
"""

from __future__ import annotations

import argparse
import os
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run")
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--views", type=int, default=4)
    a = ap.parse_args(argv)

    import numpy as np
    import torch

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins
    from mi_msdi.body.motion import load_motion
    from mi_msdi.pipeline.generate import load_inputs, scene_objects
    from mi_msdi.pipeline.options import load_config
    from mi_msdi.render.cameras import film_size
    from mi_msdi.render.scene import SceneSpec, build_renderer

    o = load_config(os.path.join(a.run, "config.yaml"))
    body, objects, _, human, _ = load_inputs(o)
    X = load_motion(os.path.join(a.run, "motion.npz")).X
    frames = list(range(0, len(X), a.every))
    with torch.no_grad():
        means, quats, scales = human.pose(X[frames])
    width, height = film_size(o.res, o.aspect)
    spec = SceneSpec(human.posed_cloud(X[0]).detach(), scene_objects(o), width=width, height=height, spp=o.spp)
    R = build_renderer(spec, os.path.join(a.run, "assets"), frame_points=means.reshape(-1, 3)[::50].numpy())
    views = range(min(a.views, len(R.cameras)))

    def bridge(inp, f):
        with torch.no_grad():
            return [R.render(inp, sensor=v, seed=f).numpy() for v in views]

    def shared(inp, f):
        return R.render_views(inp, views, seed=f)

    def timed(fn):
        imgs, t0 = [], time.perf_counter()
        for k, f in enumerate(frames):
            imgs += fn(R.cloud_inputs("human", means=means[k], quats=quats[k], scales=scales[k]), f)
        return imgs, len(imgs) / (time.perf_counter() - t0)

    rows = []
    for name, fn in (("bridge, one view at a time", bridge), ("render_views, one update per frame", shared)):
        timed(fn)  # warm-up: kernels compiled
        imgs, rate = timed(fn)
        rows.append((name, rate, imgs))
    print(f"{len(frames)} frames of {a.run}, {len(views)} views, {width}x{height}, {R.spp} spp")
    print("| path | images/s | ratio | max pixel difference |")
    print("|---|---:|---:|---:|")
    base = rows[0]
    for name, rate, imgs in rows:
        d = max(float(np.abs(x - y).max()) for x, y in zip(base[2], imgs))
        print(f"| {name} | {rate:.2f} | {rate / base[1]:.2f} | {d:.3g} |")

    import drjit as dr
    import mitsuba as mi

    update = render = 0.0
    for k, f in enumerate(frames):  # where a frame's time goes
        inp = R.cloud_inputs("human", means=means[k], quats=quats[k], scales=scales[k])
        t0 = time.perf_counter()
        for key, v in inp.items():
            R.params[key] = R._to_param_type(key, mi.TensorXf(v.numpy()))
        R.params.update()
        dr.eval()
        dr.sync_thread()
        t1 = time.perf_counter()
        for v in views:
            np.array(R.integrator.render(R.scene, sensor=R.scene.sensors()[v], seed=f, spp=R.spp))
        update, render = update + t1 - t0, render + time.perf_counter() - t1
    print(
        f"\nper frame: scene update {1000 * update / len(frames):.0f} ms, {len(views)} renders "
        f"{1000 * render / len(frames):.0f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
