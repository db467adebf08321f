"""The main job, ``mi-msdi generate "<instruction>"``: plan -> coarse motion from the prior along
the planned root trajectory -> MSDI optimisation -> 4-view renders through the Mitsuba plugins,
with every output written atomically into one folder.

Outputs: plan.json, plan.png, motion.npz (SMPL-X keys), coarse.npz, view{0..3}.mp4,
frames/view{k}/NNNN.png, contact_sheet.png, scene.xml (+ assets/), metrics.json, log.txt, config.yaml
(the resolved options: ``mi-msdi generate --config RUN/config.yaml`` repeats the run), and the
marker run.json (configuration and file list; see :class:`mi_msdi.io.RunFolder`). The run is built
in ``<out>.partial/`` and renamed into place when complete; an existing ``<out>`` is replaced only
when it is an earlier run and ``overwrite`` is set. An interrupted run (error, SIGINT/SIGTERM)
leaves ``<out>.partial/`` with a checkpoint; ``resume`` continues it with the same configuration.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field, replace

import torch

from ..assets.human import GaussianHuman
from ..assets.objects import FURNITURE, SceneObject, load_gaussian_object, load_mesh_object, procedural_object
from ..config import MAX_SEED, bounded, check_ranges
from ..io import RunFolder, atomic_write_bytes
from ..body.models import load_body
from ..body.motion import FPS, Motion, save_motion
from ..planning.builtin import named_object, object_position
from ..planning.audit import plan_summary
from ..planning.llm import LLMConfig, LLMPlanner, make_plan
from .options import RUNTIME
from ..planning.plan import WORLD_LIMIT, ObjectInfo, SceneDescription
from ..planning.refine import refine
from ..metrics.vposer import load_vposer
from ..prior.contact import check_hold_height
from ..prior.load import load_prior
from ..render.cameras import ASPECT, PREVIEW_SPP, film_size, parse_aspect
from ..render.scene import StudioOptions
from ..render.scene_xml import load_any_scene
from ..prior.prior import HOLD_FEET, SampleOptions
from ..optimise.msdi import MSDIConfig
from ..stages.job import (
    ClearOver,
    CoarseSample,
    FootLock,
    HoldOwnFeet,
    LoadMotion,
    MotionJob,
    Optimise,
    PlanFeet,
    SaveMotion,
    SeatLegs,
    Stage,
    StandOnSupport,
    run_stages,
)
from ..errors import UserError


MAX_INSTRUCTION = 1000  # characters: an instruction is a sentence or a short story


@dataclass
class GenerateOptions:
    instruction: str = bounded(max_len=MAX_INSTRUCTION)  # what the human does, e.g. "jump onto the box"
    out: str = "out/generate"  # output folder
    object: str | None = None  # procedural kind; default: the one the instruction names
    # X,Z of the procedural object on the floor (m; none: ahead of the start)
    object_position: tuple[float, float] | None = bounded(None, ge=-WORLD_LIMIT, le=WORLD_LIMIT)
    object_mesh: str | None = None  # a mesh file (OBJ/GLB/PLY/STL) as the object
    object_ply: str | None = None  # a 3DGS PLY as the object
    # a scene file of several objects instead of one object: YAML or JSON (mi_msdi.assets.scene_file), or a Mitsuba
    # scene XML whose meshes are the objects (mi_msdi.render.scene_xml)
    scene: str | None = None
    human_ply: str | None = None  # a canonical-pose 3DGS human PLY (none: the procedural human)
    smplx: str | None = None  # an SMPL-X model file or folder (none: the embedded mannequin)
    prior: str | None = None  # an mi_msdi checkpoint or an official MDM model*.pt (args.json beside it)
    text_encoder: str | None = None  # "minilm" or "clip:PATH" (official MDM needs CLIP)
    humanml3d_stats: str | None = None  # folder with HumanML3D's Mean.npy/Std.npy (official MDM)
    vposer: str | None = None  # official VPoser v2 weights for the plausibility metric (default: shipped judge)
    llm: LLMConfig | None = None
    best_effort: bool = False  # carry out what the planner understands of an instruction and note what it leaves out (off: refuse such an instruction with the parts named)
    msdi: MSDIConfig = field(default_factory=MSDIConfig)
    prior_only: bool = False  # the raw coarse sample and the passes, no optimisation
    foot_lock: bool = True  # final two-bone IK pass pinning contact feet (before/after in metrics.json)
    footsteps: bool = True  # plan footsteps along the path: they condition the prior, MSDI and the foot lock
    stage_prompts: bool = True  # sample and distil each stage of the plan (the walk, the sit, the jump, ...) with its own prompt (off: the plan's one motion prompt throughout)
    views: int = bounded(4, ge=1, le=4)  # preview views (1-4: azimuth 0, 90, 180, 270 degrees)
    res: int = bounded(256, ge=8, le=4096)  # preview film width in pixels
    aspect: float = ASPECT  # preview film width / height
    spp: int = bounded(PREVIEW_SPP, ge=1, le=4096)  # preview samples per pixel
    count: int = bounded(20000, ge=1, le=1_000_000)  # Gaussians of the procedural human
    render_every: int = bounded(1, ge=1, le=100_000)  # render every k-th frame for the previews
    sample_steps: int = bounded(SampleOptions.steps, ge=1, le=1000)  # DDIM steps of the coarse sample
    hold_feet: float = HOLD_FEET  # coarse sample: feet lower than this (m) above standing, or labelled in contact, held still at every step (0: off)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # planning, sampling and the human's Gaussians
    resume: bool = False  # continue an interrupted run from <out>.partial/
    overwrite: bool = False  # replace an earlier run in ``out`` (never a folder mi_msdi did not write)
    progress: bool = True  # progress output

    def validate(self) -> None:
        """Reject option values that cannot give a result, before any work (one line each)."""
        check_ranges(self)
        parse_aspect(self.aspect)
        check_hold_height(self.hold_feet, "hold_feet")
        if not isinstance(self.instruction, str) or not self.instruction or not self.instruction.strip():
            raise UserError('instruction: expected a non-empty text, e.g. "walk to the table"')
        given = [k for k in ("object", "object_mesh", "object_ply", "scene") if getattr(self, k) is not None]
        if len(given) > 1:
            raise UserError(f"give at most one of object, object_mesh, object_ply, scene (got {', '.join(given)})")
        self.msdi.validate()

    def config(self) -> dict:
        """What determines the result (stored in the run's marker, compared on --resume); no
        credentials: the LLM endpoint is recorded redacted."""
        d = asdict(self)
        for k in RUNTIME:
            d.pop(k)
        if self.llm is not None:
            d["llm"] = self.llm.public()
        return d

    def config_yaml(self) -> str:
        """``config.yaml`` of a run: :meth:`config` as YAML; ``mi-msdi generate --config`` reads it
        back (``mi_msdi.config.load_yaml``) and repeats the run."""
        import yaml

        from ..config import to_plain

        head = (
            "# mi-msdi generate --config config.yaml --out NEW repeats this run (options given as well\n"
            "# override the file); the LLM's key, if any, comes from the environment.\n"
        )
        return head + yaml.safe_dump(to_plain(self.config()), sort_keys=False, width=100)


def scene_objects(o: GenerateOptions) -> list[SceneObject]:
    """The run's objects: a scene file's, a user's mesh or PLY, or a procedural one (named in the
    options or in the instruction), or none."""
    if o.scene:
        return load_any_scene(o.scene)
    if o.object_mesh:
        return [load_mesh_object(o.object_mesh)]
    if o.object_ply:
        return [load_gaussian_object(o.object_ply)]
    kind = o.object if o.object is not None else named_object(o.instruction, FURNITURE)
    if kind is None:
        return []
    pos = o.object_position if o.object_position is not None else object_position(o.instruction)
    return [procedural_object(kind, position=(pos[0], 0.0, pos[1]))]


def _scene_xml(o: GenerateOptions, objects: list[SceneObject], cams, frames: int) -> str:
    shapes = []
    for obj in objects:
        if obj.mesh is not None:
            c = ", ".join(f"{v:.3f}" for v in obj.color)
            shapes.append(f'''    <shape type="ply" id="{obj.name}">
        <string name="filename" value="assets/{obj.name}.ply"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="{c}"/></bsdf>
    </shape>''')
    cam = cams[0]
    human = (
        f'<string name="gaussians" value="{os.path.abspath(o.human_ply)}"/>'
        if o.human_ply
        else f'<integer name="count" value="{o.count}"/>'
    )
    body = f'<string name="body" value="{os.path.abspath(o.smplx)}"/>' if o.smplx else ""
    return f'''<!-- Re-renders any frame of this result:
     import mi_msdi, mitsuba as mi; mi_msdi.init(); scene = mi.load_file("scene.xml", frame=10)
     mi.util.write_bitmap("frame10.png", mi.render(scene))
     RGB by default; aovs=true appends two channels, alpha (1 - transmittance) and depth (m):
     mi.load_file("scene.xml", frame=10, aovs="true") -> (H, W, 5) -->
<scene version="3.0.0">
    <default name="frame" value="0"/>
    <default name="spp" value="16"/>
    <default name="width" value="{cam.width}"/>
    <default name="height" value="{cam.height}"/>
    <default name="aovs" value="false"/>
    <integrator type="gaussian_rf"><boolean name="aovs" value="$aovs"/></integrator>
    <sensor type="perspective">
        <float name="fov" value="{cam.fov}"/>
        <string name="fov_axis" value="x"/>
        <transform name="to_world">
            <lookat origin="{", ".join(f"{v:.4f}" for v in cam.origin)}" target="{", ".join(f"{v:.4f}" for v in cam.target)}" up="0, 1, 0"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
            <string name="pixel_format" value="rgb"/><rfilter type="box"/></film>
    </sensor>
    <shape type="gaussian_human" id="human">
        {human}
        {body}
        <string name="motion" value="motion.npz"/>
        <integer name="frame" value="$frame"/>
    </shape>
{chr(10).join(shapes)}
    <shape type="rectangle" id="floor">
        <transform name="to_world"><scale value="{StudioOptions().floor_size / 2:g}"/><rotate x="1" angle="-90"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.55, 0.55, 0.55"/></bsdf>
    </shape>
    <emitter type="directional" id="sun"><vector name="direction" x="-0.4" y="-1" z="-0.5"/><rgb name="irradiance" value="2.5"/></emitter>
    <emitter type="constant" id="sky"><rgb name="radiance" value="0.35, 0.4, 0.5"/></emitter>
</scene>
<!-- frames: 0..{frames - 1} -->
'''


def load_inputs(o: GenerateOptions, cache: dict | None = None):
    """Load and check every input file (body, object, prior, human PLY, LLM settings) before any
    long work, so that a bad file fails in seconds, not after the optimisation. ``cache``: a dict
    kept between jobs (``mi-msdi batch``'s workers) in which the read-only models are kept by what
    they were loaded from, so a worker loads each once."""
    cache = {} if cache is None else cache

    def once(key, make):
        if key not in cache:
            cache[key] = make()
        return cache[key]

    body = once(("body", o.smplx), lambda: load_body(o.smplx or "mannequin"))
    objects = scene_objects(o)
    prior = once(
        ("prior", o.prior, o.text_encoder, o.humanml3d_stats),
        lambda: load_prior(o.prior, o.text_encoder, o.humanml3d_stats),
    )
    human = once(
        ("human", o.smplx, o.human_ply, o.count, o.seed),
        lambda: GaussianHuman.create(o.human_ply or "procedural", body, count=o.count, seed=o.seed),
    )
    judge = once(("vposer", o.vposer), lambda: load_vposer(o.vposer))
    if o.llm is not None:
        LLMPlanner(o.llm)  # checks the endpoint URL
    return body, objects, prior, human, judge


def generate(o: GenerateOptions, log=print, cache: dict | None = None) -> dict:
    """Run the whole job; returns the metrics. See the module docstring for the outputs.
    ``cache``: see :func:`load_inputs` (the result does not depend on it)."""
    o.validate()
    run = RunFolder(o.out, o.config(), overwrite=o.overwrite, resume=o.resume, log=log)
    run.check()  # a bad --out fails before the inputs are loaded
    torch.manual_seed(o.seed)
    inputs = load_inputs(o, cache)
    torch.manual_seed(o.seed)  # the same random stream whether the inputs were loaded or kept
    with run:
        return _generate(o, run, inputs, log)


def motion_stages(o: GenerateOptions, coarse: str | None = None, checkpoint: str | None = None) -> list[Stage]:
    """The motion stages of a run with options ``o``, in order (:mod:`mi_msdi.stages.job`): the
    footstep plan, the coarse sample (saved to ``coarse``; resuming, read from it), its legs seated,
    MSDI (checkpointed to ``checkpoint``), the hand-written passes and the foot lock."""
    if o.resume and coarse is not None and os.path.isfile(coarse):
        sample: list[Stage] = [LoadMotion(coarse)]
    else:
        sample = [
            CoarseSample(o.sample_steps, o.seed, o.hold_feet),
            SeatLegs("seat_legs (coarse)"),
            *([SaveMotion(coarse)] if coarse is not None else []),
        ]
    optimise: list[Stage] = (
        [] if o.prior_only else [HoldOwnFeet(o.hold_feet), Optimise(o.msdi, checkpoint, o.resume, o.progress)]
    )
    return [
        *([PlanFeet()] if o.footsteps else []),
        *sample,
        *optimise,
        SeatLegs(),  # again: MSDS pulls the legs toward the standing poses it knows
        StandOnSupport(),
        ClearOver(),
        *([FootLock()] if o.foot_lock else []),
    ]


def _generate(o: GenerateOptions, run: RunFolder, inputs, log) -> dict:
    from ..metrics.evaluate import motion_metrics
    from ..planning.draw import draw_plan
    from ..render.images import write_uint8_png
    from ..render.scene import SceneSpec, build_renderer
    from ..render.views import render_views

    t0 = time.time()
    lines: list[str] = []

    def say(msg):
        lines.append(msg)
        log(msg)

    body, objects, prior, human, judge = inputs
    seconds: dict[str, float] = {}
    tick = time.perf_counter()
    atomic_write_bytes(run.path("config.yaml"), o.config_yaml().encode())
    scene = SceneDescription.of_body(o.instruction, [ObjectInfo.from_object(x) for x in objects], body)
    plan = make_plan(scene, o.llm, check=lambda p: refine(p, scene), best_effort=o.best_effort)
    traj = refine(plan, scene)
    if not o.stage_prompts:
        traj = replace(traj, stages=[])
    atomic_write_bytes(
        run.path("plan.json"), json.dumps({"scene": scene.to_json(), **traj.to_json()}, indent=1).encode()
    )
    write_uint8_png(run.path("plan.png"), draw_plan(traj, scene))
    say(
        f"plan ({plan.planner}): {traj.frames} frames, gait {plan.gait}, prompt {plan.motion_prompt!r}; "
        + "; ".join(traj.notes)
    )
    say(f"plan: {plan_summary(plan)}")
    if traj.stages:
        say(f"stages: {traj.stage_summary()}")

    seconds["plan"] = time.perf_counter() - tick

    stages = motion_stages(o, coarse=run.path("coarse.npz"), checkpoint=run.path("checkpoint.pt"))
    job = run_stages(MotionJob(body, objects, traj, prior, log=say), stages)
    seconds.update(job.seconds)
    X = job.X
    save_motion(Motion(X), run.path("motion.npz"))
    atomic_write_bytes(run.path("history.json"), json.dumps(job.history).encode())

    tick = time.perf_counter()
    frames_idx = list(range(0, len(X), max(1, o.render_every)))
    with torch.no_grad():
        means, quats, scales = human.pose(X[frames_idx])
    width, height = film_size(o.res, o.aspect)
    spec = SceneSpec(human.posed_cloud(X[0]).detach(), objects, width=width, height=height, spp=o.spp)
    renderer = build_renderer(spec, run.path("assets"), frame_points=means.reshape(-1, 3)[::50].numpy())
    cams = renderer.cameras[: o.views]
    views = [
        [img[..., :3] for img in imgs]
        for imgs in render_views(renderer, (means, quats, scales), frames_idx, run.path(), FPS, o.views, o.progress)
    ]
    atomic_write_bytes(run.path("scene.xml"), _scene_xml(o, objects, cams, len(X)).encode())
    seconds["previews"] = time.perf_counter() - tick

    tick = time.perf_counter()
    metrics = motion_metrics(X, body, traj, objects, prior, views=views, judge=judge)
    if "foot_lock" in job.reports:
        metrics["foot_lock"] = {k: v for k, v in job.reports["foot_lock"].items() if k != "moved_cm"}
    metrics["passes"] = job.passes()  # how far each hand-written pass moved the joints (cm)
    seconds["metrics"] = time.perf_counter() - tick
    metrics["stages"] = {name: {"seconds": s, **(job.reports.get(name) or {})} for name, s in seconds.items()}
    metrics["seconds"] = time.time() - t0
    say(
        "time: "
        + ", ".join(f"{name} {s:.1f} s" for name, s in seconds.items())
        + f"; in all {metrics['seconds']:.1f} s"
    )
    atomic_write_bytes(run.path("metrics.json"), json.dumps(metrics, indent=1).encode())
    say("metrics: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, float)))
    atomic_write_bytes(run.path("log.txt"), ("\n".join(lines) + "\n").encode())
    ck = run.path("checkpoint.pt")
    if os.path.isfile(ck):
        os.unlink(ck)
    final = run.commit()
    log(f"generate: wrote {final}/ in {time.time() - t0:.1f} s")
    return metrics
