"""The command line: every option of every subcommand has help and shows its default."""

import argparse
import dataclasses

import pytest

from mi_msdi.cli import build_parser


def _subcommands():
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def test_every_option_has_help_and_its_default():
    missing = []
    for name, parser in _subcommands().items():
        fmt = parser._get_formatter()
        for action in parser._actions:
            if not action.option_strings or isinstance(action, argparse._HelpAction):
                continue
            text = fmt._get_help_string(action) if action.help else ""
            if (
                not action.help
                or not action.help.strip()
                or not any(w in text for w in ("default", "(none:", "required"))
            ):
                missing.append(f"{name} {action.option_strings[0]}")
    assert not missing, missing


def test_generate_help_lists_every_setting():
    """Every GenerateOptions field (nested ones too) can be reached from the command line."""
    import dataclasses

    from mi_msdi.pipeline.generate import GenerateOptions

    parser = _subcommands()["generate"]
    dests = {a.dest for a in parser._actions}
    flags = set(parser.parse_args(["x"]).generated)

    def paths(cls, prefix=""):
        for f in dataclasses.fields(cls):
            t = f.default_factory() if f.default_factory is not dataclasses.MISSING else None
            if dataclasses.is_dataclass(t):
                yield from paths(type(t), prefix + f.name + ".")
            else:
                yield prefix + f.name

    reach = flags | {"instruction", "seed", "llm"} | dests
    unreachable = [p for p in paths(GenerateOptions) if p not in reach]
    assert not unreachable, unreachable


def test_suite_and_final_render_options_come_from_their_dataclasses():
    """`eval --suite` and `render --final` options are the fields of SuiteOptions/FinalOptions
    (defaults once); what is typed reaches the runs' GenerateOptions / the render options."""
    from mi_msdi.cli import _from_options
    from mi_msdi.pipeline.suite import SuiteOptions
    from mi_msdi.render.final import FinalOptions

    p = build_parser()
    args = p.parse_args(["eval", "--suite", "--res", "64", "--iterations", "7", "--workers", "2"])
    so = _from_options(SuiteOptions, args)
    assert (so.res, so.iterations, so.workers, so.count) == (64, 7, 2, SuiteOptions.count)
    base = so.base(prior="p.pt")
    assert (base.res, base.msdi.iterations, base.count, base.render_every, base.prior) == (64, 7, 10000, 2, "p.pt")
    args = p.parse_args(["render", "RUN", "--final", "--camera", "follow", "--no-denoise", "--shutter", "0.5"])
    from mi_msdi.config import given, with_changes

    o = with_changes(FinalOptions("RUN"), given(args, args.generated))
    assert (o.camera, o.denoise, o.shutter, o.res) == ("follow", False, 0.5, FinalOptions.res)
    import pytest

    with pytest.raises(ValueError, match="workers = 0: expected an integer >= 1"):
        SuiteOptions(workers=0)
    from mi_msdi.pipeline.batch import RayOptions

    args = p.parse_args(["batch", "jobs.jsonl", "--out", "o", "--cpus-per-job", "2"])
    assert _from_options(RayOptions, args) == RayOptions(cpus_per_job=2)
    with pytest.raises(ValueError, match="cpus_per_job = 0"):
        RayOptions(cpus_per_job=0)
    with pytest.raises(ValueError, match="eval --suite: cpus_per_job = 0"):
        SuiteOptions(cpus_per_job=0)
    with pytest.raises(ValueError, match="eval --suite: seeds = 0"):
        SuiteOptions(seeds=0)
    with pytest.raises(SystemExit):  # the bounds at parse time: the error names the flag
        p.parse_args(["eval", "--suite", "--res", "4"])
    from mi_msdi.pipeline.eval_prior import EvalOptions

    with pytest.raises(ValueError, match="eval-prior: samples = 0"):
        EvalOptions(samples=0)


def test_settings_with_a_fixed_set_of_values_list_them_and_reject_others(tmp_path):
    """A ``Literal`` field becomes an option with argparse choices, and a YAML value outside
    the set is a one-line ConfigError naming the key."""
    import pytest

    from mi_msdi.cli import build_parser
    from mi_msdi.config import ConfigError, load_yaml
    from mi_msdi.pipeline.generate import GenerateOptions

    p = build_parser()
    assert p.parse_args(["generate", "walk", "--msdi.collision", "points"]).__dict__["msdi.collision"] == "points"
    with pytest.raises(SystemExit):
        p.parse_args(["generate", "walk", "--msdi.collision", "mesh"])
    f = tmp_path / "run.yaml"
    f.write_text("instruction: walk\nmsdi:\n  collision: mesh\n")
    with pytest.raises(ConfigError, match=r"msdi.collision: expected one of 'sdf', 'points', got 'mesh'"):
        load_yaml(GenerateOptions, str(f))
    f.write_text("instruction: walk\nmsdi:\n  collision: points\n")
    assert load_yaml(GenerateOptions, str(f)).msdi.collision == "points"


def test_debug_shows_the_traceback_of_an_error_that_is_otherwise_one_line(tmp_path, capsys, monkeypatch):
    from mi_msdi.cli import main
    from mi_msdi.planning.plan import PlanError

    args = ["plan", "levitate", "--out", str(tmp_path)]
    assert main(args) == 2 and "does not understand" in capsys.readouterr().err
    with pytest.raises(PlanError, match="does not understand"):
        main(["--debug", *args])
    monkeypatch.setenv("MI_MSDI_DEBUG", "1")
    with pytest.raises(PlanError):
        main(args)


def test_a_bug_shows_its_traceback_and_every_package_error_is_a_user_error(tmp_path, capsys, monkeypatch):
    """Only a UserError becomes one line (exit 2): a ValueError or KeyError raised by a bug inside
    a command propagates with its traceback. Every error type the package raises for bad input
    derives from UserError."""
    import importlib

    import mi_msdi.planning.llm as planner
    from mi_msdi.cli import main
    from mi_msdi.errors import UserError

    for kind in (ValueError, KeyError):

        def broken(*a, _kind=kind, **k):
            raise _kind("a bug deep in the planner")

        monkeypatch.setattr(planner, "plan_builtin", broken)
        with pytest.raises(kind, match="a bug deep in the planner"):
            main(["plan", "walk to the table", "--out", str(tmp_path)])
    for module, name in (
        ("mi_msdi.assets.ply", "PLYError"),
        ("mi_msdi.body.motion", "MotionError"),
        ("mi_msdi.prior.prior", "PriorError"),
        ("mi_msdi.planning.plan", "PlanError"),
        ("mi_msdi.corpus.build", "CorpusError"),
        ("mi_msdi.corpus.captures", "CaptureError"),
        ("mi_msdi.prior.text", "TextEncoderError"),
        ("mi_msdi.metrics.vposer", "VPoserError"),
        ("mi_msdi.assets.objects", "ObjectError"),
        ("mi_msdi.config", "ConfigError"),
        ("mi_msdi.io", "OutputError"),
        ("mi_msdi.safeload", "UnsafeFileError"),
        ("mi_msdi.body.features", "FeatureError"),
        ("mi_msdi.cli", "CLIError"),
    ):
        assert issubclass(getattr(importlib.import_module(module), name), UserError), name


def test_a_command_parses_with_only_its_own_option_tables_loaded():
    """`mi-msdi --help` and `mi-msdi plan ...` build no other command's options, so they load
    neither torch nor Mitsuba (the option tables of generate, render --final and train-prior
    import the modules they configure); each command's parser is the full one's."""
    import subprocess
    import sys

    code = (
        "import sys, contextlib, io\nfrom mi_msdi.cli import build_parser, main\n"
        "with contextlib.redirect_stdout(io.StringIO()) as out:\n"
        "    try: main(['--help'])\n    except SystemExit: pass\n"
        "assert 'generate' in out.getvalue() and 'eval-prior' in out.getvalue()\n"
        "build_parser('plan').parse_args(['plan', 'sit on the chair', '--object', 'chair'])\n"
        "print(sorted(m for m in ('torch', 'mitsuba', 'drjit') if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
    full, only = build_parser(), build_parser("plan")
    argv = ["plan", "walk to the box", "--object", "box@1,2", "--heading", "90"]
    assert vars(full.parse_args(argv)) == vars(only.parse_args(argv))


@dataclasses.dataclass
class _Helped:
    steps: int = 3  # the end-of-line comment
    # the comment lines right above a field,
    # joined
    rate: float = 0.5
    # a comment above a field with its own end-of-line comment is not its help
    seed: int = 0  # its own
    bare: int = 1


def test_a_fields_help_is_its_end_of_line_comment_or_the_comment_lines_above_it():
    """The option tables' help (``config.field_help``): what the formatter leaves of a long
    comment is a block above the field."""
    from mi_msdi.config import field_help

    assert field_help(_Helped) == {
        "steps": "the end-of-line comment",
        "rate": "the comment lines right above a field, joined",
        "seed": "its own",
    }


def test_no_libllvm_is_one_line_and_any_other_import_error_a_bug_with_its_traceback(monkeypatch, capsys):
    import mi_msdi.cli as cli
    from mi_msdi._llvm import LLVMNotFoundError

    def no_llvm(args):
        raise LLVMNotFoundError("no libLLVM >= 16 found: apt install libllvm19")

    def bug(args):
        raise ImportError("cannot import name 'nonesuch' from 'mi_msdi.body'")

    monkeypatch.setattr(cli, "cmd_info", no_llvm)
    assert cli.main(["info"]) == 2
    assert capsys.readouterr().err.strip() == "mi-msdi: error: no libLLVM >= 16 found: apt install libllvm19"
    monkeypatch.setattr(cli, "cmd_info", bug)
    with pytest.raises(ImportError, match="nonesuch"):
        cli.main(["info"])


def test_training_settings_are_bounded_beside_their_fields():
    """TrainConfig's ranges are its fields' bounds (one line naming the field and what it takes;
    a float field is not called an integer), and the cross-field rules stay."""
    from mi_msdi.prior.prior import PriorError, TrainConfig

    for bad, message in (
        ({"ema": 2}, "ema = 2: expected a finite number >= 0 and <= 1"),
        ({"steps": 0}, "steps = 0: expected an integer >= 1"),
        ({"lr": 0.0}, "lr = 0.0: expected a finite number > 0"),
        ({"loss_gamma": 0.5}, "loss_gamma = 0.5: expected >= 1"),
        ({"expert_from": 0.9}, "give --init CHECKPOINT"),
    ):
        with pytest.raises(PriorError, match=message):
            TrainConfig(**bad)
    assert TrainConfig(loss_gamma=float("inf")).loss_gamma == float("inf")  # the v-loss
