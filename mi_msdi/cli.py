"""Command-line interface: ``mi-msdi <command>``.

Commands
    info     what mi_msdi runs on (variant, libLLVM, versions)
    demo     render the embedded Gaussian human and a table from the 4 default views
    render   render a Mitsuba scene XML to EXR + PNG, or a generated run (--final, lit Gaussians)
    bind     bind a canonical-pose 3DGS human PLY to a body and write it as one bound PLY
    generate the main job: instruction -> plan -> prior sample -> MSDI -> renders + metrics
    eval     metrics of a run, or the evaluation suite (--suite)
    plan     plan a root trajectory (built-in planner or an OpenAI-compatible LLM)
    export   write a run's motion as HumanML3D files (new_joint_vecs, new_joints)
    build-corpus  build the prior's training corpus from packaged motion capture (extra: corpus)
    train-prior   train the motion prior (default config: <= 60 min on 2 CPU cores)
    train-vposer  train the VPoser-layout plausibility judge on the corpus poses (~4 min)
    eval-prior    evaluate a prior (denoising, MSDS repair, sample statistics)
    sample        sample a motion from the prior, optionally along a root trajectory

Errors in inputs are reported as one line (``mi-msdi: error: ...``) with exit status 2.
"""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys

from .errors import UserError


class CLIError(UserError):
    pass


# -- argument types: each rejects a bad value in the parser with a message naming the option --------


def _int_at_least(low: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {v}")
        return v

    parse.__name__ = f"integer >= {low}"
    return parse


def _float_in(low: float = -math.inf, high: float = math.inf, low_open: bool = False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v) or v < low or v > high or (low_open and v == low):
            rng = f"{'(' if low_open else '['}{low:g}, {high:g}]"
            raise argparse.ArgumentTypeError(f"expected a finite number in {rng}, got {text!r}")
        return v

    parse.__name__ = "number"
    return parse


def _xz(text: str) -> tuple[float, float]:
    """'X,Z' in metres (finite, within the planner's world)."""
    from .planning.plan import WORLD_LIMIT

    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        x, z = (float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Z in metres, e.g. 0,2, got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(z) and abs(x) <= WORLD_LIMIT and abs(z) <= WORLD_LIMIT):
        raise argparse.ArgumentTypeError(f"expected finite X,Z within +-{WORLD_LIMIT:g} m, got {text!r}")
    return x, z


def _frames_spec(text: str) -> str:
    from .render.final import parse_frames

    try:
        parse_frames(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).split(": ", 1)[1]) from None
    return text


def _aspect(text: str) -> float:
    from .render.cameras import parse_aspect

    try:
        return parse_aspect(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: " + str(e).split(": ", 1)[1]) from None


ASPECT_HELP = "film width:height, e.g. 16:9 (default) or 1:1; --res is the width in pixels"


def _object_spec(text: str) -> str:
    kind, at, pos = text.partition("@")
    if not kind or (at and not pos):
        raise argparse.ArgumentTypeError(f"expected KIND[@X,Z], e.g. table@0,2, got {text!r}")
    if pos:
        _xz(pos)
    return text


POSITIVE = _int_at_least(1)
COUNT = _int_at_least(0)


def _mitsuba_error(path: str, e: Exception, overrides: dict) -> str:
    """Mitsuba's loader message as one line, with every item of its lists kept."""
    import re

    lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
    if not lines:
        return f"{path}: {type(e).__name__}"
    head = re.sub(r"^\[[\w.]+:\d+\]\s*", "", lines[0])
    if "Traceback (most recent call last)" in str(e):  # a Python plugin raised
        where = re.search(r"\(line \d+, col \d+\)", head)
        cause = re.sub(r"^\w+(Error|Exception): ", "", lines[-1])
        return f"{path}{' ' + where.group(0) if where else ''}: {cause}"
    items = [ln.lstrip("- ").strip() for ln in lines[1:]]
    if head.startswith("Found unused parameters"):
        names = [i.lstrip("$").split("=", 1)[0] for i in items]
        try:
            with open(path) as f:
                known = sorted(set(re.findall(r'<default\s+name="([^"]+)"', f.read())))
        except OSError:
            known = []
        return f"{path}: -D {', '.join(names)}: the scene has no such parameter" + (
            f"; its parameters are {', '.join(known)}" if known else " (it declares no <default> parameters)"
        )
    return f"{path}: {head.rstrip(':')}" + (": " + "; ".join(items) if items else "")


def _known_errors():
    """What the command line prints as one line: a :class:`~mi_msdi.errors.UserError` (every
    package error type derives from it). Any other exception is a bug and shows its traceback."""
    return (UserError,)


# ---------------------------------------------------------------------------------------------


def cmd_info(args) -> int:
    import torch

    import mi_msdi

    mi_msdi.init()
    import drjit as dr
    import mitsuba as mi

    print(f"mi_msdi {mi_msdi.__version__}")
    print(f"mitsuba {mi.__version__}, drjit {dr.__version__}, torch {torch.__version__}")
    print(f"variant {mi.variant()}")
    print(f"libLLVM {os.environ.get('DRJIT_LIBLLVM_PATH', '(Dr.Jit default search)')}")
    print(
        f"LLVM backend {'available' if dr.has_backend(dr.JitBackend.LLVM) else 'MISSING'}; "
        f"CUDA backend {'available' if dr.has_backend(dr.JitBackend.CUDA) else 'not available'}"
    )
    return 0


def _from_options(cls, args):
    """The dataclass ``cls`` with the generated options the user typed applied."""
    from .config import given, with_changes

    return with_changes(cls(), given(args, args.generated))


def cmd_demo(args) -> int:
    from .pipeline.demo import DemoOptions, run_demo

    run_demo(_from_options(DemoOptions, args), show_progress=not args.quiet)
    return 0


def cmd_render(args) -> int:
    import numpy as np

    import mi_msdi

    mi_msdi.init()  # Dr.Jit, Mitsuba and the plugins the scene may use
    import mitsuba as mi

    from .render.images import write_exr, write_png

    if os.path.isdir(args.scene):
        if not args.final:
            raise CLIError(f"{args.scene} is a folder: add --final to render a generated run, or give a scene XML")
        from .config import given, with_changes
        from .render.final import FinalOptions, render_final

        o = FinalOptions(args.scene, out=args.out, exposure=args.exposure)
        shared = {
            k: v for k, v in (("spp", args.spp or None), ("view", args.view), ("aspect", args.aspect)) if v is not None
        }
        render_final(with_changes(o, {**shared, **given(args, args.generated)}))
        return 0
    if not os.path.isfile(args.scene):
        raise CLIError(f"{args.scene}: scene file not found")
    overrides = {}
    for kv in args.define or []:
        if "=" not in kv:
            raise CLIError(f"-D {kv!r}: expected NAME=VALUE")
        k, v = kv.split("=", 1)
        overrides[k] = v
    try:
        scene = mi.load_file(args.scene, **overrides)
    except Exception as e:  # noqa: BLE001  (Mitsuba raises RuntimeError with the plugin's message)
        raise CLIError(_mitsuba_error(args.scene, e, overrides)) from None
    img = np.array(mi.render(scene, spp=args.spp or 0, seed=args.seed))
    base = os.path.splitext(args.out or "render.exr")[0]
    write_exr(
        base + ".exr",
        img,
        channels=("R", "G", "B", "A", "depth")[: img.shape[-1]]
        if img.shape[-1] <= 5
        else tuple(f"C{i}" for i in range(img.shape[-1])),
    )
    write_png(base + ".png", img[..., :3], args.exposure, args.view or "srgb")
    print(f"render: wrote {base}.exr and {base}.png ({img.shape[1]}x{img.shape[0]})")
    return 0


def cmd_bind(args) -> int:
    from .assets.gaussians import read_ply, write_ply
    from .assets.binding import bind
    from .body.models import load_body

    body = load_body(args.body)
    cloud = read_ply(args.input)
    kept, _, report = bind(cloud, body.rest_vertices(), body.faces, max_distance=args.max_distance, verbose=False)
    write_ply(kept, args.out)
    print(
        f"bind: {report.kept} Gaussians bound to {body.name} (culled {report.culled} farther than "
        f"{args.max_distance} m; max kept distance {report.max_distance:.4f} m) -> {args.out}"
    )
    return 0


def _scene_objects(args):
    from .assets.objects import load_gaussian_object, load_mesh_object, procedural_object
    from .planning.builtin import object_position

    objs = []
    if getattr(args, "scene", None):
        from .render.scene_xml import load_any_scene

        objs += load_any_scene(args.scene)
    for spec in args.object or []:
        kind, _, pos = spec.partition("@")
        x, z = _xz(pos) if pos else object_position(args.instruction)  # as generate places it
        objs.append(procedural_object(kind, position=(x, 0.0, z)))
    for path in args.object_mesh or []:
        objs.append(load_mesh_object(path))
    for path in getattr(args, "object_ply", None) or []:
        objs.append(load_gaussian_object(path))
    return objs


def cmd_plan(args) -> int:
    import json

    from .render.images import write_uint8_png

    from .io import atomic_write_bytes
    from .planning.draw import draw_plan
    from .planning.audit import plan_summary
    from .planning.llm import LLMConfig, make_plan
    from .planning.plan import ObjectInfo, SceneDescription
    from .planning.refine import refine

    from .body.models import load_body

    objs = _scene_objects(args)
    sx, sz = args.start
    scene = SceneDescription.of_body(
        args.instruction,
        [ObjectInfo.from_object(o) for o in objs],
        load_body(args.smplx),
        start=(sx, sz),
        heading=math.radians(args.heading),
    )
    llm = LLMConfig.from_env(base_url=args.llm_url, model=args.llm_model, allow_fallback=args.fallback)
    traj = refine(make_plan(scene, llm, best_effort=args.best_effort), scene)
    os.makedirs(args.out, exist_ok=True)
    atomic_write_bytes(
        os.path.join(args.out, "plan.json"), json.dumps({"scene": scene.to_json(), **traj.to_json()}, indent=1).encode()
    )
    write_uint8_png(os.path.join(args.out, "plan.png"), draw_plan(traj, scene))
    p = traj.plan
    print(f"plan ({p.planner}): {traj.frames} frames at {traj.fps:g} fps, gait {p.gait}, prompt {p.motion_prompt!r}")
    end = traj.pelvis[-1]
    print(f"  from ({sx:.2f}, {sz:.2f}) to ({end[0]:.2f}, {end[2]:.2f}), pelvis height {end[1]:.2f} m")
    print(f"  {plan_summary(p)}")
    if traj.stages:
        print(f"  stages: {traj.stage_summary()}")
    for n in traj.notes:
        print(f"  note: {n}")
    print(f"  wrote {args.out}/plan.json and plan.png")
    return 0


def generate_options(args):
    """GenerateOptions from ``--config`` (or the defaults), then every option the user typed, as
    dotted keys and presets (:func:`mi_msdi.pipeline.options.merge`, as a batch file's)."""
    from .config import given, with_changes
    from .pipeline.generate import GenerateOptions
    from .pipeline.options import load_config, merge
    from .optimise.msdi import ABLATIONS
    from .planning.llm import LLMConfig

    changes = given(args, args.generated)
    sources = [k for k in ("object", "object_mesh", "object_ply", "scene") if changes.get(k) is not None]
    if len(sources) > 1:
        raise CLIError("give at most one of --object, --object-mesh, --object-ply, --scene")
    if args.config:
        base = load_config(args.config, where="--config " + args.config)
    elif not args.instruction:
        raise CLIError('give an instruction, e.g. "walk to the table", or --config RUN/config.yaml')
    else:
        base = GenerateOptions(args.instruction)
    if args.instruction:
        changes["instruction"] = args.instruction
    if args.seed is not None:
        changes["seed"] = args.seed
    off = [t for t in ABLATIONS if getattr(args, f"no_{t}")]
    if off:
        changes["off"] = off
    o = merge(base, changes)
    llm = LLMConfig.from_env(base_url=args.llm_url, model=args.llm_model, allow_fallback=args.fallback)
    if llm is None and o.llm is not None:  # from the file: its endpoint, credentials from the environment
        llm = LLMConfig.from_env(
            base_url=o.llm.base_url, model=o.llm.model, allow_fallback=args.fallback or o.llm.allow_fallback
        )
    return with_changes(o, {"llm": llm})


def cmd_generate(args) -> int:
    from .pipeline.generate import generate

    generate(generate_options(args))
    return 0


def _require_ray() -> None:
    try:
        import ray  # noqa: F401
    except ImportError:
        raise CLIError(
            "this command runs its jobs on Ray, which is not installed: pip install 'mi_msdi[batch]' "
            "(or pip install ray==2.60.0)"
        ) from None


def cmd_batch(args) -> int:
    from .pipeline.batch import RayOptions, read_jobs, run_batch

    jobs = read_jobs(args.jobs, args.out)  # a bad jobs file fails before Ray starts
    _require_ray()
    rows = run_batch(jobs, args.out, _from_options(RayOptions, args), show_progress=not args.quiet)
    return 1 if any(r["status"] == "failed" for r in rows) else 0


def cmd_eval(args) -> int:
    if args.suite:
        from .pipeline.suite import PROMPTS, SuiteOptions, run_suite

        so = _from_options(SuiteOptions, args)
        extra = {"aspect": args.aspect} if args.aspect is not None else {}
        base = so.base(
            prior=args.prior,
            text_encoder=args.text_encoder,
            humanml3d_stats=args.humanml3d_stats,
            vposer=args.vposer,
            progress=not args.quiet,
            **extra,
        )
        if not so.tables_only:
            _require_ray()
        run_suite(
            so.out,
            base,
            variants=so.chosen(),
            ray_options=so,
            seeds=so.seeds,
            corpus=so.corpus,
            tables_only=so.tables_only,
            prompts=[PROMPTS[i] for i in so.numbers()],
            numbers=so.numbers(),
        )
        print(f"eval: wrote {so.out}/suite.md, suite.csv, suite.png")
        return 0
    if not args.run or not os.path.isdir(args.run):
        raise CLIError("give a run folder written by `mi-msdi generate`, or --suite")
    from .io import read_json

    m = read_json(os.path.join(args.run, "metrics.json"), "metrics")
    if args.vposer is not None:  # judge the run's motion again with the user's pose prior
        from .body.motion import load_motion
        from .metrics.evaluate import plausibility
        from .metrics.vposer import load_vposer

        judge = load_vposer(args.vposer)
        motion_path = os.path.join(args.run, "motion.npz")
        if not os.path.isfile(motion_path):
            raise CLIError(f"{motion_path}: missing; --vposer judges the run's motion.npz")
        m.update(plausibility(load_motion(motion_path).X, judge))
        m["plausibility_judge"] = judge.info.get("source", args.vposer)
    for k, v in m.items():
        print(f"{k:>28}: {v}")
    return 0


def cmd_export(args) -> int:
    """A run's motion in HumanML3D's files: DIR/new_joint_vecs/NAME.npy and DIR/new_joints/NAME.npy."""
    import numpy as np

    from .body.humanml3d import motion_to_humanml3d
    from .body.models import load_body
    from .body.motion import load_motion
    from .io import atomic_write
    from .render.final import run_assets

    src = args.run
    if os.path.isdir(src):
        src = os.path.join(src, "motion.npz")
        body = load_body(run_assets(args.run).get("smplx") or args.smplx or "mannequin")
    else:
        body = load_body(args.smplx or "mannequin")
    if not os.path.isfile(src):
        raise CLIError(f"{src}: not found; give a run folder written by `mi-msdi generate` or a motion .npz")
    motion = load_motion(src, fps=None, body=body)
    if abs(motion.fps - 20) > 1e-3:
        from .body.motion import resample

        motion = resample(motion, 20)
    if len(motion) < 2:
        raise CLIError(f"{src}: {len(motion)} frame; HumanML3D features need at least 2")
    name = args.name or os.path.basename(os.path.normpath(args.run)).removesuffix(".npz")
    if not name or "/" in name or name.startswith("."):
        raise CLIError(f"--name {name!r}: expected a file name without '/' (e.g. 000001)")
    vecs, joints = motion_to_humanml3d(motion.X, body)
    for sub, arr in (("new_joint_vecs", vecs), ("new_joints", joints)):
        atomic_write(
            os.path.join(args.humanml3d, sub, name + ".npy"),
            lambda tmp, a=arr: np.save(tmp, a.numpy().astype(np.float32)),
        )
    print(
        f"export: {len(vecs)} frames of HumanML3D features -> {args.humanml3d}/new_joint_vecs/{name}.npy and "
        f"new_joints/{name}.npy (HumanML3D's recover_from_ric of the features)"
    )
    return 0


def cmd_build_corpus(args) -> int:
    from .corpus.build import CorpusOptions, build_corpus

    build_corpus(args.out, _from_options(CorpusOptions, args), cache=args.cache)
    return 0


def cmd_train_prior(args) -> int:
    import torch

    from .config import given, with_changes
    from .prior.prior import SHIPPED_MODEL, TrainConfig, train_prior

    if not os.path.isfile(args.corpus):
        raise CLIError(f"{args.corpus}: corpus not found; build it with `mi-msdi build-corpus --out {args.corpus}`")
    torch.set_num_threads(args.threads)
    changes = given(args, args.generated)
    model = with_changes(
        SHIPPED_MODEL, {k.removeprefix("model."): v for k, v in changes.items() if k.startswith("model.")}
    )
    cfg = with_changes(TrainConfig(), {k: v for k, v in changes.items() if not k.startswith("model.")})
    train_prior(args.corpus, args.out, model, cfg, progress=not args.quiet)
    return 0


def cmd_train_vposer(args) -> int:
    import torch

    from .metrics.vposer import VPoserTrainConfig, train_vposer

    if not os.path.isfile(args.corpus):
        raise CLIError(f"{args.corpus}: corpus not found; build it with `mi-msdi build-corpus --out {args.corpus}`")
    torch.set_num_threads(args.threads)
    train_vposer(args.corpus, args.out, _from_options(VPoserTrainConfig, args))
    return 0


def cmd_eval_prior(args) -> int:
    import json

    from .pipeline.eval_prior import EvalOptions, evaluate_prior, format_report
    from .prior.prior import MotionPrior

    if not os.path.isfile(args.corpus):
        raise CLIError(f"{args.corpus}: corpus not found; build it with `mi-msdi build-corpus`")
    if args.export_windows:
        from .pipeline.eval_prior import export_eval_windows

        export_eval_windows(args.corpus, args.export_windows)
        print(f"eval-prior: wrote held-out windows to {args.export_windows}")
    report = evaluate_prior(MotionPrior.load(args.prior), args.corpus, _from_options(EvalOptions, args))
    print(format_report(report))
    if args.json:
        from .io import atomic_write_bytes

        atomic_write_bytes(args.json, json.dumps(report, indent=1).encode())
    return 0


def cmd_sample(args) -> int:
    from .body.motion import Motion, save_motion
    from .prior.load import load_prior

    from .prior.prior import SampleOptions

    o = _from_options(SampleOptions, args)
    prior = load_prior(args.prior, args.text_encoder, args.humanml3d_stats)
    settings = dict(
        frames=o.frames,
        steps=o.steps,
        guidance=o.guidance,
        seed=o.seed,
        hold_feet=o.hold_feet,
        guidance_max_t=o.guidance_max_t,
    )
    if args.speed is None:  # the prior alone, unconstrained
        X = prior.sample(args.text, **settings)[0]
        how = "unconstrained"
    else:  # along a straight line, root and footsteps imposed, feet then put exactly on the plan
        import torch

        from .body.models import MannequinBody
        from .optimise.footlock import follow_footsteps
        from .stages.feet import feet_control, footstep_options
        from .planning.footsteps import plan_footsteps
        from .prior.prior import RootControl, line_path

        body = MannequinBody()
        pelvis, heading = line_path(o.frames, args.speed, height=float(body.rest_joints()[0, 1]) + body.floor_offset())
        feet = plan_footsteps(pelvis, heading, 20.0, footstep_options(body))
        X = prior.sample(
            args.text,
            body=body,
            control=RootControl.from_path(pelvis, heading),
            joints=feet_control(feet, pelvis, heading),
            **settings,
        )[0]
        X = follow_footsteps(
            X,
            body,
            *(torch.as_tensor(a) for a in (feet.ankle, feet.toe, feet.weight)),
            stance=torch.as_tensor(feet.stance),
        )
        how = f"along +Z at {args.speed:g} m/s with {len(feet.steps)} planned steps"
    save_motion(Motion(X), args.out)
    print(f"sample: {len(X)} frames for {args.text!r} ({how}) -> {args.out}")
    return 0


# ---------------------------------------------------------------------------------------------


# generate's short flags: another name for a setting's dotted flag (their help says which)
GENERATE_ALIASES = {"--iterations": "msdi.iterations", "--lr": "msdi.lr"}


def _generate_arguments(g: argparse.ArgumentParser) -> None:
    """generate's options: every GenerateOptions field as its dotted flag (help, default, type and
    bounds from the field), the presets (--seed, --no-<term>: pipeline.options.PRESETS), the short
    flags of :data:`GENERATE_ALIASES`, --aspect as a ratio, --quiet for --no-progress."""
    from .config import SKIP, add_field_options
    from .pipeline.generate import GenerateOptions
    from .pipeline.options import PRESETS
    from .optimise.msdi import ABLATIONS

    d = GenerateOptions("")
    g.add_argument(
        "instruction",
        nargs="?",
        default=None,
        help='what the human does, e.g. "jump onto the box" (default: the --config file\'s)',
    )
    g.add_argument(
        "--config",
        default=None,
        metavar="CONFIG.yaml",
        help="start from a run's configuration (RUN/config.yaml, or one written by hand); options given "
        "as well override it (default: none)",
    )
    g.add_argument("--seed", type=int, default=None, help=f"preset: {PRESETS['seed'][0]} (default: {d.seed})")
    for t in ABLATIONS:
        g.add_argument(
            f"--no-{t}",
            action="store_true",
            help=f"preset: {', '.join('lambda_' + n for n in ABLATIONS[t])} = 0 (default: off)",
        )
    g.add_argument(
        "--aspect",
        dest="aspect",
        type=_aspect,
        default=SKIP,
        help=f"{ASPECT_HELP.split(';')[0]} (default: {d.aspect:.4g})",
    )
    g.add_argument(
        "--quiet",
        dest="progress",
        action="store_const",
        const=False,
        default=SKIP,
        help="no progress output, as --no-progress (default: off)",
    )
    _llm_arguments(g)
    settings = g.add_argument_group("settings (GenerateOptions; in YAML and batch files the same dotted names)")
    generated = add_field_options(settings, GenerateOptions, skip=("instruction", "seed", "llm", "aspect"), defaults=d)
    types = {a.dest: a.type for a in settings._group_actions}
    for flag, path in GENERATE_ALIASES.items():
        g.add_argument(
            flag,
            dest=path,
            type=types[path],
            default=SKIP,
            metavar=path.split(".")[-1].upper(),
            help=f"short for --{path.replace('_', '-')}",
        )
    g.set_defaults(generated=generated + ["aspect"])


def _llm_arguments(p: argparse.ArgumentParser) -> None:
    """The LLM planner's endpoint, the same on `generate` and `plan` (credentials and the timeout
    come from the environment: :meth:`mi_msdi.planning.llm.LLMConfig.from_env`)."""
    p.add_argument(
        "--llm-url",
        default=None,
        help="OpenAI-compatible endpoint of the LLM planner "
        "(default: $MI_MSDI_LLM_BASE_URL; none: the built-in planner)",
    )
    p.add_argument(
        "--llm-model", default=None, help="model name at the LLM endpoint (default: $MI_MSDI_LLM_MODEL, else 'default')"
    )
    p.add_argument("--fallback", action="store_true", help="use the built-in planner if the LLM fails (default: off)")


def _prior_arguments(p: argparse.ArgumentParser, judge: bool = True) -> None:
    """The models a user can bring, the same on every command that samples or judges motion."""
    p.add_argument(
        "--prior",
        default=None,
        help="prior checkpoint: an mi_msdi one (`train-prior`) or an official MDM model*.pt with its "
        "args.json beside it (default: the shipped prior)",
    )
    p.add_argument(
        "--text-encoder",
        default=None,
        metavar="minilm|clip:PATH",
        help="text encoder of the prior: clip:PATH = a local CLIP ViT-B/32 (OpenAI's ViT-B-32.pt or an "
        "openai/clip-vit-base-patch32 folder), needed by official MDM (default: the prior's own)",
    )
    p.add_argument(
        "--humanml3d-stats",
        default=None,
        metavar="DIR",
        help="folder with HumanML3D's Mean.npy and Std.npy (official MDM checkpoints)",
    )
    if judge:
        p.add_argument(
            "--vposer",
            default=None,
            metavar="PATH",
            help="pose prior for the plausibility metric: official VPoser v2 weights (a .ckpt/.pt, or "
            "its folder) (default: the shipped VPoser-layout judge)",
        )


class _HelpFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default (unless the help already says it)."""

    def _get_help_string(self, action):
        from .config import shown_default

        text = action.help or ""
        if (
            not action.option_strings
            or "default" in text
            or "(none:" in text
            or action.default is argparse.SUPPRESS
            or isinstance(action, argparse._HelpAction)
        ):
            return text
        if action.required:
            return f"{text} (required)"
        return f"{text} (default: {shown_default(action.default)})".replace("%", "%%")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage block): ``mi-msdi generate: error: argument --lr: ...``;
    every option's default in ``--help``."""

    def __init__(self, *args, **kw):
        kw.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kw)

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _info_parser(sub) -> None:
    sub.add_parser("info", help=COMMANDS["info"]).set_defaults(func=cmd_info)


def _demo_parser(sub) -> None:
    from .config import SKIP, add_field_options
    from .pipeline.demo import DemoOptions

    d = sub.add_parser("demo", help=COMMANDS["demo"])
    d.add_argument("--quiet", action="store_true", help="no progress output")
    d.add_argument("--aspect", dest="aspect", type=_aspect, default=SKIP, help=ASPECT_HELP)
    d.set_defaults(func=cmd_demo, generated=add_field_options(d, DemoOptions, skip=("aspect",)) + ["aspect"])


def _render_parser(sub) -> None:
    from .config import add_field_options
    from .render.final import VIEWS, FinalOptions

    r = sub.add_parser(
        "render",
        help=COMMANDS["render"],
        description="SCENE.xml -> EXR + PNG; or, with --final, a run folder of `mi-msdi generate` "
        "-> physically-based EXR/PNG frames and MP4s per camera.",
    )
    r.add_argument("scene", help="a scene XML, or a run folder with --final")
    r.add_argument("--final", action="store_true", help="SCENE is a run folder: physically-based final render")
    r.add_argument(
        "--out",
        default=None,
        help="output EXR (a PNG is written beside it); with --final: the output "
        "folder (default: render.exr; with --final RUN/final)",
    )
    r.add_argument(
        "--spp",
        type=COUNT,
        default=0,
        help=f"samples per pixel (default: 0 = the scene's own; with --final {FinalOptions.spp})",
    )
    r.add_argument(
        "--view",
        default=None,
        choices=VIEWS,
        help=f"view transform of PNG/MP4 (default: srgb; with --final {FinalOptions.view})",
    )
    r.add_argument("--exposure", type=_float_in(-20, 20), default=0.0, help="exposure in stops")
    x = r.add_argument_group("scene XML")
    x.add_argument("--seed", type=int, default=0, help="sampler seed")
    x.add_argument("-D", "--define", action="append", help="scene parameter NAME=VALUE ($name in the XML)")
    f = r.add_argument_group("final renders (--final)")
    f.add_argument(
        "--aspect", type=_aspect, default=None, help=ASPECT_HELP.replace(" (default)", "") + " (default: 16:9)"
    )
    r.set_defaults(
        func=cmd_render,
        generated=add_field_options(
            f,
            FinalOptions,
            skip=("run", "out", "spp", "view", "exposure", "aspect", "progress"),
            defaults=FinalOptions(""),
        ),
    )


def _bind_parser(sub) -> None:
    from .assets.binding import MAX_DISTANCE

    b = sub.add_parser("bind", help=COMMANDS["bind"])
    b.add_argument("input")
    b.add_argument("--out", required=True, help="the bound PLY to write (required)")
    b.add_argument("--body", default="mannequin", help="'mannequin' or an SMPL-X model file/folder")
    b.add_argument(
        "--max-distance",
        type=_float_in(0, 10, low_open=True),
        default=MAX_DISTANCE,
        help="Gaussians farther than this from the body (m) are dropped",
    )
    b.set_defaults(func=cmd_bind)


def _generate_parser(sub) -> None:
    g = sub.add_parser(
        "generate",
        help=COMMANDS["generate"],
        description="Text + object -> planned, sampled, MSDI-optimised motion, previews, metrics. "
        "Every setting has an option; --config RUN/config.yaml repeats a run (options "
        "given as well override the file).",
    )
    _generate_arguments(g)
    g.set_defaults(func=cmd_generate)


def _batch_parser(sub) -> None:
    from .config import add_field_options
    from .pipeline.batch import RayOptions

    bt = sub.add_parser(
        "batch",
        help=COMMANDS["batch"],
        description="Each line of JOBS.jsonl is one job: a JSON object of generate settings, e.g. "
        '{"instruction": "jump onto the box", "seed": 3, "msdi.iterations": 50}, '
        'or {"config": "RUN/config.yaml"}; job ID writes DIR/ID/ as generate would. '
        "Finished jobs are skipped on a rerun; DIR/summary.csv and summary.md list them all.",
    )
    bt.add_argument("jobs", metavar="JOBS.jsonl", help="one JSON object per line (see the description)")
    bt.add_argument("--out", required=True, help="output folder: DIR/<job id>/ per job, summary.csv, summary.md")
    bt.add_argument("--quiet", action="store_true", help="no progress output")
    bt.set_defaults(func=cmd_batch, generated=add_field_options(bt.add_argument_group("Ray"), RayOptions))


def _eval_parser(sub) -> None:
    from .config import add_field_options
    from .pipeline.suite import SuiteOptions

    ev = sub.add_parser("eval", help=COMMANDS["eval"])
    ev.add_argument("run", nargs="?", help="a run folder written by `mi-msdi generate` (default: none; give --suite)")
    ev.add_argument(
        "--suite",
        action="store_true",
        help="run the evaluation suite (19 prompts) with its ablations instead of reading one run",
    )
    ev.add_argument("--quiet", action="store_true", help="no progress output")
    su = ev.add_argument_group("suite (--suite)")
    su.add_argument(
        "--aspect", type=_aspect, default=None, help=ASPECT_HELP.replace(" (default)", "") + " (default: generate's)"
    )
    _prior_arguments(su)
    ev.set_defaults(func=cmd_eval, generated=add_field_options(su, SuiteOptions))


def _plan_parser(sub) -> None:
    from .planning.plan import SceneDescription

    pl = sub.add_parser("plan", help=COMMANDS["plan"])
    pl.add_argument("instruction")
    pl.add_argument(
        "--object", type=_object_spec, action="append", help="procedural object KIND[@X,Z], e.g. table@0,2 (repeatable)"
    )
    pl.add_argument("--object-mesh", action="append", help="a mesh file (OBJ/GLB/PLY/STL) as an object")
    pl.add_argument("--object-ply", action="append", help="a 3DGS PLY as an object")
    pl.add_argument(
        "--scene", help="a scene file of several objects: YAML/JSON or a Mitsuba scene XML (as generate --scene)"
    )
    pl.add_argument(
        "--start",
        type=_xz,
        default=SceneDescription.start,
        help=f"pelvis start X,Z in metres (default: {','.join(map(str, SceneDescription.start))})",
    )
    pl.add_argument(
        "--heading",
        type=_float_in(-3600, 3600),
        default=math.degrees(SceneDescription.heading),
        help="start heading in degrees (0 faces +Z)",
    )
    _llm_arguments(pl)
    pl.add_argument(
        "--smplx",
        default=None,
        help="SMPL-X model file/folder whose standing and seated heights the "
        "plan uses, as generate --smplx (none: the embedded mannequin)",
    )
    pl.add_argument("--out", default="out/plan", help="output folder (plan.json, plan.png)")
    pl.add_argument(
        "--best-effort",
        action="store_true",
        help="carry out what the planner understands and note what it leaves out (default: refuse an "
        "instruction it cannot carry out whole, naming the parts)",
    )
    pl.set_defaults(func=cmd_plan)


def _export_parser(sub) -> None:
    x = sub.add_parser(
        "export",
        help=COMMANDS["export"],
        formatter_class=_HelpFormatter,
        description="HumanML3D's features of a motion, computed as its process_file does (quirks "
        "included), so that HumanML3D's tools and official models read it. A HumanML3D "
        "new_joint_vecs .npy loads back as a motion wherever a motion file is taken.",
    )
    x.add_argument("run", help="a run folder (its motion.npz and body) or a motion .npz")
    x.add_argument("--humanml3d", required=True, metavar="DIR", help="folder that gets new_joint_vecs/ and new_joints/")
    x.add_argument("--name", default=None, help="file name without .npy (default: the run folder's name)")
    x.add_argument("--smplx", default=None, help="body of a motion .npz (default: the run's own, else the mannequin)")
    x.set_defaults(func=cmd_export)


def _build_corpus_parser(sub) -> None:
    from .config import add_field_options
    from .corpus.build import CorpusOptions

    c = sub.add_parser("build-corpus", help=COMMANDS["build-corpus"])
    c.add_argument("--out", default="data/corpus.npz", help="the corpus file to write")
    c.add_argument("--cache", default="data/cache", help="download/extract cache (sdists, clips)")
    c.set_defaults(
        func=cmd_build_corpus, generated=add_field_options(c.add_argument_group("corpus settings"), CorpusOptions)
    )


def _train_prior_parser(sub) -> None:
    from .config import add_field_options
    from .prior.prior import SHIPPED_MODEL, TrainConfig

    t = sub.add_parser("train-prior", help=COMMANDS["train-prior"])
    t.add_argument("--corpus", default="data/corpus.npz", help="the corpus built by build-corpus")
    t.add_argument(
        "--out", default="data/prior.pt", help="the checkpoint to write (the shipped one is mi_msdi/data/prior.pt)"
    )
    t.add_argument("--threads", type=POSITIVE, default=2, help="torch CPU threads")
    t.add_argument("--quiet", action="store_true", help="a log line every 100 steps instead of a progress bar")
    t.set_defaults(
        generated=add_field_options(t.add_argument_group("training settings"), TrainConfig)
        + add_field_options(
            t.add_argument_group("model settings (the transformer)"),
            type(SHIPPED_MODEL),
            prefix="model.",
            skip=("model.nfeats", "model.text_dim", "model.max_len"),
            defaults=SHIPPED_MODEL,
        )
    )
    t.set_defaults(func=cmd_train_prior)


def _train_vposer_parser(sub) -> None:
    from .config import add_field_options
    from .metrics.vposer import VPoserTrainConfig

    tv = sub.add_parser("train-vposer", help=COMMANDS["train-vposer"])
    tv.add_argument("--corpus", default="data/corpus.npz", help="the corpus built by build-corpus")
    tv.add_argument("--out", default="data/vposer.pt", help="(the shipped judge is mi_msdi/data/vposer.pt)")
    tv.add_argument("--threads", type=POSITIVE, default=2, help="torch CPU threads")
    tv.set_defaults(func=cmd_train_vposer, generated=add_field_options(tv, VPoserTrainConfig))


def _eval_prior_parser(sub) -> None:
    from .config import add_field_options
    from .pipeline.eval_prior import EvalOptions

    e = sub.add_parser("eval-prior", help=COMMANDS["eval-prior"])
    e.add_argument("--prior", default=None, help="checkpoint (default: the shipped one)")
    e.add_argument("--corpus", default="data/corpus.npz", help="the corpus built by build-corpus")
    e.add_argument("--json", default=None, help="also write the report as JSON")
    e.add_argument(
        "--export-windows",
        default=None,
        metavar="NPZ",
        help="also write 8 held-out windows for the shipped prior's tests (mi_msdi/data/prior_eval_windows.npz)",
    )
    e.set_defaults(func=cmd_eval_prior, generated=add_field_options(e, EvalOptions))


def _sample_parser(sub) -> None:
    from .config import add_field_options
    from .prior.prior import SampleOptions

    sm = sub.add_parser("sample", help=COMMANDS["sample"])
    sm.add_argument("text")
    sm.add_argument("--out", default="out/sample.npz", help="the motion npz to write")
    _prior_arguments(sm, judge=False)
    sm.add_argument(
        "--speed",
        type=_float_in(0, 6, low_open=True),
        default=None,
        help="walk a straight line along +Z at this speed (m/s), with the root and footsteps imposed "
        "(default: unconstrained)",
    )
    sm.set_defaults(func=cmd_sample, generated=add_field_options(sm, SampleOptions))


COMMANDS = {  # name: the one-line help of `mi-msdi --help`
    "info": "show variant, libLLVM and versions",
    "demo": "render the embedded Gaussian human and a table (4 views)",
    "render": "render a scene XML to EXR + PNG, or a generated run (--final)",
    "bind": "bind a canonical-pose 3DGS human PLY to a body",
    "generate": "the main job: text + object -> optimised motion + 4-view renders",
    "batch": "many generate jobs at once on Ray (local by default, or a cluster)",
    "eval": "metrics of a run folder, or the evaluation suite with ablations",
    "plan": "plan a root trajectory for an instruction (JSON + top-down PNG)",
    "export": "write a run's motion as HumanML3D files (new_joint_vecs, new_joints)",
    "build-corpus": "build the prior's training corpus (needs the 'corpus' extra)",
    "train-prior": "train the motion prior",
    "train-vposer": "train the VPoser-layout plausibility judge on the corpus poses",
    "eval-prior": "evaluate a prior on held-out windows and samples",
    "sample": "sample a motion from the prior",
}
_BUILDERS = {
    "info": _info_parser,
    "demo": _demo_parser,
    "render": _render_parser,
    "bind": _bind_parser,
    "generate": _generate_parser,
    "batch": _batch_parser,
    "eval": _eval_parser,
    "plan": _plan_parser,
    "export": _export_parser,
    "build-corpus": _build_corpus_parser,
    "train-prior": _train_prior_parser,
    "train-vposer": _train_vposer_parser,
    "eval-prior": _eval_prior_parser,
    "sample": _sample_parser,
}


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), if it is one."""
    word = next((a for a in argv if not a.startswith("-")), None)
    return word if word in COMMANDS else None


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``mi-msdi`` parser. ``only``: build that command's options and leave the others' (whose
    option tables import the modules they configure: torch, Mitsuba) as their one-line help, so
    that ``mi-msdi --help`` and a command's parsing load only what it needs."""
    p = _Parser(prog="mi-msdi", description="Object-aware 4D human motion (MSDI) on Mitsuba 3")
    p.add_argument(
        "--debug",
        action="store_true",
        default=os.environ.get("MI_MSDI_DEBUG") == "1",
        help="show an error's traceback instead of its one line (also MI_MSDI_DEBUG=1)",
    )
    sub = p.add_subparsers(dest="command", required=True)
    for name, build in _BUILDERS.items():
        if only in (None, name):
            build(sub)
        else:
            sub.add_parser(name, help=COMMANDS[name])
    return p


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(_command_of(argv) or "info").parse_args(argv)
    from .interrupts import Interrupted, terminate_as_interrupt

    terminate_as_interrupt()
    from ._llvm import LLVMNotFoundError

    try:  # commands that render set up Dr.Jit and Mitsuba on first use: no libLLVM is the user's to fix
        return args.func(args)
    except LLVMNotFoundError as e:  # (any other ImportError is a bug and shows its traceback)
        if args.debug:
            raise
        return _fail(str(e))
    except _known_errors() as e:
        if args.debug:
            raise
        return _fail(" ".join(str(e).strip().strip('"').split()) or type(e).__name__)
    except OSError as e:  # permissions, full disk, a file where a folder should be ...
        if args.debug:
            raise
        where = f"{e.filename}: " if e.filename else ""
        return _fail(f"{where}{e.strerror or e}")
    except KeyboardInterrupt as e:
        sys.stdout.flush()
        msg = e.message if isinstance(e, Interrupted) else "interrupted"
        hint = ""
        if getattr(args, "command", None) == "batch":
            hint = "; finished jobs are kept: rerun the same command to continue"
        if getattr(args, "command", None) == "generate":
            argv_ = list(argv)
            cmd = "mi-msdi " + " ".join(shlex.quote(a) for a in argv_ + ([] if "--resume" in argv_ else ["--resume"]))
            hint = f"; continue with: {cmd}"
        print(f"\nmi-msdi: {msg}{hint}", file=sys.stderr)
        return 130


def _fail(msg: str) -> int:
    print(f"mi-msdi: error: {msg}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
