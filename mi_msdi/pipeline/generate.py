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
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np
import torch

from ..assets.human import GaussianHuman
from ..assets.objects import FURNITURE, SceneObject, load_gaussian_object, load_mesh_object, procedural_object
from ..config import MAX_SEED, bounded, check_ranges
from ..io import RunFolder, atomic_write_bytes
from ..body.models import BodyModel, load_body
from ..body.motion import FPS, Motion, joint_positions, save_motion
from ..planning.builtin import distance_away, named_object
from ..planning.footsteps import Footsteps, FootstepOptions, observed_footsteps, plan_footsteps
from ..planning.audit import plan_summary
from ..planning.llm import LLMConfig, LLMPlanner, make_plan
from ..planning.plan import WORLD_LIMIT, ObjectInfo, SceneDescription
from ..planning.refine import Trajectory, refine
from ..metrics.vposer import load_vposer
from ..prior.contact import check_hold_height
from ..prior.load import load_prior
from ..render.cameras import ASPECT, film_size, parse_aspect
from ..render.scene import StudioOptions
from ..prior.prior import HOLD_FEET, JointControl, MotionPrior, RootControl, SampleOptions
from ..optimise.msdi import MSDIConfig, MSDIOptimizer, MSDIProblem


MAX_INSTRUCTION = 1000  # characters: an instruction is a sentence or a short story


@dataclass
class GenerateOptions:
    instruction: str = bounded(max_len=MAX_INSTRUCTION)  # what the human does, e.g. "jump onto the box"
    out: str = "out/generate"  # output folder
    object: str | None = None  # procedural kind; default: the one the instruction names
    object_position: tuple[float, float] | None = None
    object_mesh: str | None = None
    object_ply: str | None = None
    human_ply: str | None = None
    smplx: str | None = None
    prior: str | None = None  # an mi_msdi checkpoint or an official MDM model*.pt (args.json beside it)
    text_encoder: str | None = None  # "minilm" or "clip:PATH" (official MDM needs CLIP)
    humanml3d_stats: str | None = None  # folder with HumanML3D's Mean.npy/Std.npy (official MDM)
    vposer: str | None = None  # official VPoser v2 weights for the plausibility metric (default: shipped judge)
    llm: LLMConfig | None = None
    best_effort: bool = False  # carry out what the planner understands of an instruction and note what it leaves out (off: refuse such an instruction with the parts named)
    msdi: MSDIConfig = field(default_factory=MSDIConfig)
    prior_only: bool = False
    foot_lock: bool = True  # final two-bone IK pass pinning contact feet (before/after in metrics.json)
    footsteps: bool = True  # plan footsteps along the path: they condition the prior, MSDI and the foot lock
    stage_prompts: bool = True  # sample and distil each stage of the plan (the walk, the sit, the jump, ...) with its own prompt (off: the plan's one motion prompt throughout)
    views: int = bounded(4, ge=1, le=4)  # preview views (1-4: azimuth 0, 90, 180, 270 degrees)
    res: int = bounded(256, ge=8, le=4096)  # preview film width in pixels
    aspect: float = ASPECT  # preview film width / height
    spp: int = bounded(4, ge=1, le=4096)  # preview samples per pixel
    count: int = bounded(20000, ge=1, le=1_000_000)  # Gaussians of the procedural human
    render_every: int = bounded(1, ge=1, le=100_000)  # render every k-th frame for the previews
    sample_steps: int = bounded(SampleOptions.steps, ge=1, le=1000)  # DDIM steps of the coarse sample
    hold_feet: float = HOLD_FEET  # coarse sample: feet lower than this (m) above standing, or labelled in contact, held still at every step (0: off)
    seed: int = bounded(0, ge=0, le=MAX_SEED)  # planning, sampling and the human's Gaussians
    resume: bool = False
    overwrite: bool = False  # replace an earlier run in ``out`` (never a folder mi_msdi did not write)
    progress: bool = True

    def validate(self) -> None:
        """Reject option values that cannot give a result, before any work (one line each)."""
        check_ranges(self)
        parse_aspect(self.aspect)
        check_hold_height(self.hold_feet, "hold_feet")
        if not isinstance(self.instruction, str) or not self.instruction or not self.instruction.strip():
            raise ValueError("instruction: expected a non-empty text, e.g. \"walk to the table\"")
        if self.object_position is not None and not all(math.isfinite(v) and abs(v) <= WORLD_LIMIT
                                                        for v in self.object_position):
            raise ValueError(f"object_position = {self.object_position}: expected finite X,Z within "
                             f"+-{WORLD_LIMIT:g} m")
        self.msdi.validate()

    def config(self) -> dict:
        """What determines the result (stored in the run's marker, compared on --resume); no
        credentials: the LLM endpoint is recorded redacted."""
        d = asdict(self)
        for k in ("out", "resume", "overwrite", "progress"):
            d.pop(k)
        if self.llm is not None:
            d["llm"] = self.llm.public()
        return d

    def config_yaml(self) -> str:
        """``config.yaml`` of a run: :meth:`config` as YAML; ``mi-msdi generate --config`` reads it
        back (``mi_msdi.config.load_yaml``) and repeats the run."""
        import yaml

        from ..config import to_plain

        head = ("# mi-msdi generate --config config.yaml --out NEW repeats this run (options given as well\n"
                "# override the file); the LLM's key, if any, comes from the environment.\n")
        return head + yaml.safe_dump(to_plain(self.config()), sort_keys=False, width=100)


def scene_objects(o: GenerateOptions) -> list[SceneObject]:
    if o.object_mesh:
        return [load_mesh_object(o.object_mesh)]
    if o.object_ply:
        return [load_gaussian_object(o.object_ply)]
    kind = o.object if o.object is not None else named_object(o.instruction, FURNITURE)
    if kind is None:
        return []
    if o.object_position is not None:
        pos = o.object_position
    else:  # "a table two meters away": that far in front, else 2.5 m
        d = distance_away(o.instruction)
        pos = (0.0, float(d) if d else 2.5)
    return [procedural_object(kind, position=(pos[0], 0.0, pos[1]))]


HEIGHT_PULL = 0.5  # soft inpainting weight of the plan's pelvis height where the plan does not prescribe it


def footstep_options(body: BodyModel) -> FootstepOptions:
    """Foot and leg geometry of ``body``'s rest pose for footstep planning: half the ankles'
    spacing, the ankle above the sole, the ankle-to-toe length, the toe joint above the sole, the
    leg's length (99.5 % of thigh + shin) and where the hips are below the pelvis."""
    from ..optimise.footlock import ankle_lift

    r, v = body.rest_joints(), body.rest_vertices()
    sole = float(v[:, 1].min())
    lift = ankle_lift(body)
    foot = v[(v[:, 1] < sole + 0.08) & (v[:, 0] * float(r[7, 0] - r[8, 0]) > 0), 2] - r[7, 2]  # the left sole, along Z
    leg = min(float((r[k] - r[h]).norm() + (r[a] - r[k]).norm()) for h, k, a in ((1, 4, 7), (2, 5, 8)))
    return FootstepOptions(lateral=float(abs(r[7, 0] - r[8, 0])) / 2, ankle_height=(lift[7] + lift[8]) / 2,
                           foot_length=float((r[10] - r[7])[[0, 2]].norm()),
                           toe_height=float((r[10, 1] + r[11, 1]) / 2) - sole,
                           sole=(float(-foot.min()), float(foot.max())), leg=0.995 * leg,
                           hip_lateral=float(abs(r[1, 0] - r[2, 0])) / 2,
                           hip_drop=float(r[0, 1] - (r[1, 1] + r[2, 1]) / 2))


def plan_feet(traj: Trajectory, body: BodyModel, objects) -> Footsteps:
    """The footstep plan of a trajectory (:func:`mi_msdi.planning.footsteps.plan_footsteps`) on
    the surfaces the plan stands on (:func:`plan_ground`). A jump leaves the feet free from its
    take-off; a sit keeps them where they stand after its turn while the pelvis goes back and
    down onto the seat."""
    ground = plan_ground(traj, objects)
    known = np.asarray(traj.height_known, bool)
    opts, surface = footstep_options(body), (lambda xz: ground(torch.as_tensor(xz)).numpy())
    if traj.plan.gait == "sit" and known.any():
        k = int(np.argmax(known))
        return plan_footsteps(traj.pelvis[:k], traj.heading[:k], traj.fps, opts, ground=surface).held_to(traj.frames)
    free_from = int(np.argmax(known)) + 4 if traj.plan.gait == "jump" and known.any() else None  # after the dip
    return plan_footsteps(traj.pelvis, traj.heading, traj.fps, opts, ground=surface, free_from=free_from)


def own_feet(X0: torch.Tensor, body: BodyModel, hold_feet: float, ground=None) -> Footsteps | None:
    """Without a footstep plan, the coarse sample's own feet (its stances held while sampling,
    ``hold_feet``) as the plan MSDI and the foot lock keep (:func:`observed_footsteps`): MSDS
    alone pulls the legs back toward the prior's slower gait and slides them (suite,
    no-footsteps: OmniControl skating 0.15 with it, 0.025 with this). Where ``ground`` ((M,2) xz
    -> (M,) heights, :func:`plan_ground`) puts a support under a foot the foot is left free (the
    prior's feet stay on the floor there: held, they stood 7-13 cm inside the step and the
    platform). None when the sample was not held."""
    if hold_feet <= 0:
        return None
    with torch.no_grad():
        J = joint_positions(X0, body)[:, :22]
    fs = observed_footsteps(J[:, [7, 8]].numpy(), J[:, [10, 11]].numpy(), FPS)
    if ground is not None:
        toe = J[:, [10, 11]][..., [0, 2]].reshape(-1, 2)
        raised = (ground(toe) > 0.01).reshape(-1, 2).numpy()
        fs.weight[raised] = 0.0
    return fs


def feet_control(feet: Footsteps, pelvis: np.ndarray, heading: np.ndarray) -> JointControl:
    """A footstep plan as known feature channels of the feet (ankles 7, 8 and toes 10, 11),
    relative to the root path pelvis (N,3), ``heading`` (N,) it was planned on."""
    w = np.concatenate([feet.weight, feet.weight], 1)
    return JointControl.from_world(np.concatenate([feet.ankle, feet.toe], 1), (7, 8, 10, 11), w, pelvis, heading)


def coarse_motion(prior: MotionPrior, traj: Trajectory, body: BodyModel, steps: int, seed: int,
                  feet: Footsteps | None = None, hold_feet: float = HOLD_FEET) -> torch.Tensor:
    """Sample the prior along the planned trajectory: the plan's per-frame facing and speed (and
    height where it prescribes one) are imposed on the root channels of the features at every
    denoising step, and with ``feet`` the planned footsteps on the feet's channels, so the legs
    are sampled for that speed, turning and stepping; elsewhere the pelvis is pulled softly
    toward the plan's standing height (``HEIGHT_PULL``; some samples otherwise walk 10-15 cm
    crouched). Feet in contact are held still at every step (``hold_feet``,
    :mod:`mi_msdi.prior.contact`). A plan of stages samples each stage with its own prompt, blended
    across the seams (:mod:`mi_msdi.prior.stages`). Plans longer than the prior's trained length are
    sampled in overlapping windows. Placed at the plan's start."""
    control = RootControl.from_path(traj.pelvis, traj.heading, traj.height_known, height_pull=HEIGHT_PULL)
    X = prior.sample(traj.plan.motion_prompt, frames=traj.frames, steps=steps, control=control, seed=seed,
                     body=body, heading=float(traj.heading[0]), origin=(float(traj.pelvis[0, 0]),
                                                                        float(traj.pelvis[0, 2])),
                     joints=feet_control(feet, traj.pelvis, traj.heading) if feet is not None else None,
                     hold_feet=hold_feet, stages=traj.stages or None)
    return X[0]


def seat_legs(X: torch.Tensor, body: BodyModel, traj: Trajectory) -> torch.Tensor:
    """For a "sit" plan, bend the legs into a seated pose and stand the torso up as the planned
    pelvis goes down onto the seat (weight 0 standing .. 1 seated,
    :func:`mi_msdi.optimise.footlock.seated_legs`, :func:`~mi_msdi.optimise.footlock.upright_torso`);
    other plans are returned unchanged. The prior has no sitting in its data: lowered onto a seat
    with straight legs the body goes through the seat and floor, and the collision term lifts it
    off; a sample for the sofa folded forward as its pelvis went down (head at 0.56 m, below the
    pelvis, an elbow 21 cm into the seat)."""
    from ..optimise.footlock import seated_legs, upright_torso

    if traj.plan.gait != "sit":
        return X
    y = traj.pelvis[:, 1]
    drop = float(y[0] - y.min())  # down onto the seat (and up again after it, for a stand-up)
    if drop < 0.05:
        return X
    w = torch.as_tensor(np.clip((y[0] - y) / drop, 0.0, 1.0) * traj.height_known, dtype=X.dtype)
    up = (2 * w).clamp_max(1.0)  # upright by halfway down (the sample folded over to its knees there)
    risen = torch.as_tensor((np.arange(len(y)) > int(np.argmin(y))) & traj.height_known)  # a stand-up and after it
    up = torch.where(risen, 1.0, up)  # ... ends upright (the prior's stand-up ended stooped 29 degrees forward)
    k, k_up = w > 0, (w > 0) | risen  # legs only where seated: a straight leg's IK at weight 0 still turns its knee
    Y = X.clone()
    heading = torch.as_tensor(traj.heading, dtype=X.dtype)
    Y[k_up] = upright_torso(X[k_up], up[k_up], heading[k_up])  # facing the plan (a stand-up sample spun 360 degrees)
    Y[k] = seated_legs(Y[k], body, w[k], heading[k])
    return Y


def landing_frame(on_top: np.ndarray) -> int:
    """The first frame of the last run of ``on_top`` frames (the planned pelvis at its final height):
    where the body comes to stand on the top. A jump's arc passes that height on its way up too."""
    off = np.nonzero(~on_top)[0]
    return int(off[-1]) + 1 if len(off) else 0


def stand_on_support(X: torch.Tensor, body: BodyModel, traj: Trajectory, objects) -> torch.Tensor:
    """For a plan that ends with the feet on an object's top, put the feet on that top over the
    frames the planned pelvis is at its final height (ramped in over 4 frames,
    :func:`mi_msdi.optimise.footlock.standing_legs`); other plans are returned unchanged. After a
    jump both feet land at once: they reach down over the 3 frames before the landing and are
    planted under where the hips are in the last frame, while the body stands up from the landing
    over half a second (:func:`mi_msdi.optimise.footlock.upright_torso`; the prior's jumps end
    bent forward at the waist) (in the suite's jump the pelvis still
    travels ~12 cm after the landing, and feet kept under the hips slid with it: no planted frame
    there). After a step the body may walk on across the top (0.57 m on the suite's platform):
    there the feet go under the hips and the footstep plan places them, and the body stands up
    over the half second after it reaches the top's height (a step onto a 0.5-m box ended
    stooped 60 degrees on the top)."""
    from ..optimise.footlock import standing_legs, upright_torso

    name = traj.plan.contact_object("feet_on_top")
    obj = next((o for o in objects if o.name == name), None)
    if obj is None:
        return X
    on_top = np.isclose(traj.pelvis[:, 1], traj.pelvis[-1, 1]) & traj.height_known
    if not on_top[-1]:
        return X
    jump = traj.plan.gait == "jump"
    k0 = landing_frame(on_top)
    w = np.clip((np.arange(len(X)) - k0 + 1 + (3 if jump else 0)) / 4.0, 0.0, 1.0)
    h = torch.full((len(X),), obj.support_height(), dtype=X.dtype)
    place = None
    up = np.clip((np.arange(len(X)) - k0) / (0.5 * FPS), 0.0, 1.0)  # standing up over half a second
    X = upright_torso(X, torch.as_tensor(up, dtype=X.dtype))
    if jump:  # the feet where the hips come to rest
        with torch.no_grad():
            place = joint_positions(X[-1:], body)[0, [1, 2]][:, [0, 2]]  # (2,2) the hips' x, z at the end
    return standing_legs(X, body, torch.as_tensor(w, dtype=X.dtype), h, place=place)


def clear_over(X: torch.Tensor, body: BodyModel, traj: Trajectory, objects, margin: float = 0.25) -> torch.Tensor:
    """For a jump over an object, tuck the feet up to just above its top while the planned pelvis is
    over its footprint (grown by ``margin``), blended in and out over a few frames
    (:func:`mi_msdi.optimise.footlock.standing_legs`: soles flat at that height under the hips);
    other plans are returned unchanged. The prior's jumps glide with straight legs: over a 0.5-m
    box its lower foot rose 21 cm and its legs went through the box."""
    from ..optimise.footlock import standing_legs

    name = traj.plan.contact_object("jump_over")
    obj = next((o for o in objects if o.name == name), None)
    if obj is None:
        return X
    lo, hi = obj.aabb
    xz = traj.pelvis[:, [0, 2]]
    over = np.all((xz >= lo[[0, 2]] - margin) & (xz <= hi[[0, 2]] + margin), axis=1).astype(float)
    w = np.convolve(np.pad(over, 2, mode="edge"), np.ones(5) / 5, mode="valid")  # in and out over 5 frames
    if not w.any():
        return X
    h = torch.full((len(X),), float(hi[1]) + 0.05, dtype=X.dtype)
    return standing_legs(X, body, torch.as_tensor(w, dtype=X.dtype), h)


def plan_ground(traj: Trajectory, objects):
    """The surface feet stand on: the floor (y = 0), and the support surface of each object the
    plan puts the feet on top of, over its footprint. ``(M,2) xz -> (M,)`` heights."""
    names = {c.object for c in traj.plan.contacts if c.kind == "feet_on_top"}
    tops = [(torch.as_tensor(o.aabb[0][[0, 2]]), torch.as_tensor(o.aabb[1][[0, 2]]), o.support_height())
            for o in objects if o.name in names]

    def ground(xz: torch.Tensor) -> torch.Tensor:
        h = torch.zeros(len(xz), dtype=xz.dtype)
        for lo, hi, top in tops:
            inside = ((xz >= lo.to(xz.dtype)) & (xz <= hi.to(xz.dtype))).all(-1)
            h = torch.where(inside, torch.clamp_min(h, top), h)
        return h

    return ground


def lock_feet(X: torch.Tensor, body: BodyModel, traj: Trajectory, objects, contact: torch.Tensor | None,
              feet: Footsteps | None = None):
    """The final foot-lock pass. ``contact`` (N,4), the optimiser's estimate of the prior's foot
    contacts, pins the contact feet, and every sole is put on the floor or on the top the plan
    stands on (:func:`plan_ground`); then, with a footstep plan ``feet``, the feet are put on it
    where it holds them (:func:`mi_msdi.optimise.footlock.follow_footsteps`). Where the plan leaves
    a foot free (e.g. the landing of a jump), and without ``contact``, the contacts are
    HumanML3D's rule on X, none where the plan expects none (take-off, flight). Returns the locked
    motion and the gait figures before and after it."""
    from ..body import features as hml
    from ..metrics.evaluate import gait_figures
    from ..optimise.footlock import follow_footsteps, foot_lock
    from ..optimise.msdi import support_heights

    if contact is None or feet is not None:  # the optimiser's estimate is the plan's stance there
        with torch.no_grad():
            contact = hml.motion_to_features(X, body)[:, hml.CONTACTS]
        supports = {o.name: o.support_height() for o in objects
                    if any(c.object == o.name and c.kind == "feet_on_top" for c in traj.plan.contacts)}
        contact = contact * support_heights(traj, supports)[1][:, None]
    ankles = contact[:, [0, 2]] > 0.5  # left ankle 7, right ankle 8
    before = gait_figures(X, body)
    if feet is not None:
        ankles = ankles & (torch.as_tensor(feet.weight) < 1e-6)
    ground = plan_ground(traj, objects)
    Y = foot_lock(X, body, ankles, ground=ground)
    if feet is not None:  # last, so that nothing moves the feet off the plan where it holds them
        Y = follow_footsteps(Y, body, torch.as_tensor(feet.ankle), torch.as_tensor(feet.toe), torch.as_tensor(feet.weight),
                             stance=torch.as_tensor(feet.stance))
        # and where it lets a foot go (a running swing, a jump's flight), no sole into the surface
        free = torch.as_tensor(feet.weight) < 1e-6
        if bool(free.any()):  # a walk the plan holds throughout skips the vertex pass
            Y = foot_lock(Y, body, torch.zeros_like(ankles), ground=ground, only=free)
    return Y, {"before": before, "after": gait_figures(Y, body), "contact_frames": ankles.sum(0).tolist(),
               "planned_steps": 0 if feet is None else len(feet.steps)}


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
    human = (f'<string name="gaussians" value="{os.path.abspath(o.human_ply)}"/>' if o.human_ply
             else f'<integer name="count" value="{o.count}"/>')
    body = f'<string name="body" value="{os.path.abspath(o.smplx)}"/>' if o.smplx else ""
    return f'''<!-- Re-renders any frame of this result:
     import mi_msdi, mitsuba as mi; scene = mi.load_file("scene.xml", frame=10)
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
            <lookat origin="{', '.join(f'{v:.4f}' for v in cam.origin)}" target="{', '.join(f'{v:.4f}' for v in cam.target)}" up="0, 1, 0"/>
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
    prior = once(("prior", o.prior, o.text_encoder, o.humanml3d_stats),
                 lambda: load_prior(o.prior, o.text_encoder, o.humanml3d_stats))
    human = once(("human", o.smplx, o.human_ply, o.count, o.seed),
                 lambda: GaussianHuman.create(o.human_ply or "procedural", body, count=o.count, seed=o.seed))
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


def _generate(o: GenerateOptions, run: RunFolder, inputs, log) -> dict:
    from ..metrics.evaluate import motion_metrics, pass_displacement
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
    passes: dict[str, dict[str, float]] = {}
    atomic_write_bytes(run.path("config.yaml"), o.config_yaml().encode())
    scene = SceneDescription.of_body(o.instruction, [ObjectInfo.from_object(x) for x in objects], body)
    plan = make_plan(scene, o.llm, check=lambda p: refine(p, scene), best_effort=o.best_effort)
    traj = refine(plan, scene)
    if not o.stage_prompts:
        traj = replace(traj, stages=[])
    atomic_write_bytes(run.path("plan.json"), json.dumps({"scene": scene.to_json(), **traj.to_json()},
                                                         indent=1).encode())
    write_uint8_png(run.path("plan.png"), draw_plan(traj, scene))
    say(f"plan ({plan.planner}): {traj.frames} frames, gait {plan.gait}, prompt {plan.motion_prompt!r}; "
        + "; ".join(traj.notes))
    say(f"plan: {plan_summary(plan)}")
    if traj.stages:
        say(f"stages: {traj.stage_summary()}")

    feet = plan_feet(traj, body, objects) if o.footsteps else None
    if feet is not None:
        say(f"footsteps: {len(feet.steps)} steps ({feet.steps_per_second(traj.fps):.2f} per second)")
    coarse_path = run.path("coarse.npz")
    if o.resume and os.path.isfile(coarse_path):
        from ..body.motion import load_motion

        X0 = load_motion(coarse_path).X
    else:
        sampled = coarse_motion(prior, traj, body, o.sample_steps, o.seed, feet, o.hold_feet)
        X0 = seat_legs(sampled, body, traj)
        passes["seat_legs (coarse)"] = pass_displacement(sampled, X0, body)
        save_motion(Motion(X0), coarse_path)
    say(f"coarse motion: {len(X0)} frames from the prior along the planned trajectory")

    kept = feet  # the feet MSDI and the foot lock hold
    if o.prior_only:
        X = X0
        history: list[dict] = []
    else:
        if kept is None:
            kept = own_feet(X0, body, o.hold_feet, plan_ground(traj, objects))
        problem = MSDIProblem(body, plan.motion_prompt, traj, objects, prior, footsteps=kept)
        opt = MSDIOptimizer(problem, o.msdi)
        X, history = opt.run(X0, checkpoint=run.path("checkpoint.pt"), resume=o.resume, progress=o.progress)
        if history:
            say("MSDI: " + ", ".join(f"{k} {v:.4g}" for k, v in history[-1].items()
                                     if k != "iteration" and isinstance(v, float)))
    if not torch.isfinite(X).all():
        raise RuntimeError("optimisation produced a non-finite motion; nothing written (rerun with --resume "
                           "after lowering --lr)")
    Y = seat_legs(X, body, traj)  # again: MSDS pulls the legs toward the standing poses it knows
    passes["seat_legs"], X = pass_displacement(X, Y, body), Y
    Y = stand_on_support(X, body, traj, objects)
    passes["stand_on_support"], X = pass_displacement(X, Y, body), Y
    Y = clear_over(X, body, traj, objects)
    passes["clear_over"], X = pass_displacement(X, Y, body), Y
    lock_report = None
    if o.foot_lock:
        contact = opt.contact if not o.prior_only and opt.contact is not None else None
        Y, lock_report = lock_feet(X, body, traj, objects, contact, kept)
        passes["foot_lock"], X = pass_displacement(X, Y, body), Y
        say("foot lock: skating (OmniControl) {:.3f} -> {:.3f}, planted {:.2f} -> {:.2f}".format(
            lock_report["before"]["skating_omnicontrol"], lock_report["after"]["skating_omnicontrol"],
            lock_report["before"]["planted"], lock_report["after"]["planted"]))
    save_motion(Motion(X), run.path("motion.npz"))
    atomic_write_bytes(run.path("history.json"), json.dumps(history).encode())

    # -- render ----------------------------------------------------------------------------------
    frames_idx = list(range(0, len(X), max(1, o.render_every)))
    with torch.no_grad():
        means, quats, scales = human.pose(X[frames_idx])
    width, height = film_size(o.res, o.aspect)
    spec = SceneSpec(human.posed_cloud(X[0]).detach(), objects, width=width, height=height, spp=o.spp)
    renderer = build_renderer(spec, run.path("assets"), frame_points=means.reshape(-1, 3)[::50].numpy())
    cams = renderer.cameras[: o.views]
    views = [[img[..., :3] for img in imgs] for imgs in
             render_views(renderer, (means, quats, scales), frames_idx, run.path(), FPS, o.views, o.progress)]
    atomic_write_bytes(run.path("scene.xml"), _scene_xml(o, objects, cams, len(X)).encode())

    metrics = motion_metrics(X, body, traj, objects, prior, views=views, judge=judge)
    if lock_report is not None:
        metrics["foot_lock"] = lock_report
    metrics["passes"] = passes  # how far each hand-written pass moved the joints (cm)
    metrics["seconds"] = time.time() - t0
    atomic_write_bytes(run.path("metrics.json"), json.dumps(metrics, indent=1).encode())
    say("metrics: " + ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if isinstance(v, float)))
    atomic_write_bytes(run.path("log.txt"), ("\n".join(lines) + "\n").encode())
    ck = run.path("checkpoint.pt")
    if os.path.isfile(ck):
        os.unlink(ck)
    final = run.commit()
    log(f"generate: wrote {final}/ in {time.time() - t0:.1f} s")
    return metrics
