"""One vocabulary for generate's settings (mi_msdi.pipeline.options): the command line, a
``--config`` YAML file and a batch file's line give the same options for the same settings, and
the presets (seed, off) stand for the same dotted keys through each door."""

import json

import pytest

from mi_msdi.cli import build_parser, generate_options
from mi_msdi.config import ConfigError
from mi_msdi.pipeline.batch import job_options
from mi_msdi.pipeline.options import PRESETS, expand, merge


def _cli(*argv):
    return generate_options(build_parser("generate").parse_args(["generate", *argv]))


def test_the_command_line_a_config_file_and_a_batch_line_give_the_same_options(tmp_path):
    cli = _cli("walk to the box", "--seed", "3", "--no-collision", "--msdi.iterations", "7", "--res", "64")
    line = {"instruction": "walk to the box", "seed": 3, "off": ["collision"], "msdi": {"iterations": 7}, "res": 64}
    batch = job_options(line, "jobs.jsonl:1", str(tmp_path))
    (tmp_path / "run.yaml").write_text(
        "instruction: walk to the box\nseed: 3\n'off': [collision]\nmsdi.iterations: 7\nres: 64\n"
    )
    yaml = _cli("--config", str(tmp_path / "run.yaml"))
    assert cli == batch == yaml
    assert (cli.seed, cli.msdi.seed, cli.msdi.iterations, cli.res) == (3, 3, 7, 64)
    assert cli.msdi.weights.lambda_collision == 0.0 and cli.msdi.weights.lambda_msds > 0


def test_a_preset_expands_within_its_layer_so_a_later_layer_wins(tmp_path):
    run = _cli("walk to the box", "--seed", "1")
    (tmp_path / "config.yaml").write_text(run.config_yaml())  # a run's file: seed and msdi.seed both written
    again = _cli("--config", str(tmp_path / "config.yaml"), "--seed", "5")
    assert (again.seed, again.msdi.seed) == (5, 5)  # the command line's seed sets MSDI's too
    apart = _cli("walk", "--seed", "5", "--msdi.seed", "2")
    assert (apart.seed, apart.msdi.seed) == (5, 2)
    assert expand({"seed": 4}) == {"seed": 4, "msdi.seed": 4}
    assert set(expand({"off": ["contacts"]})) == {f"msdi.weights.lambda_{n}" for n in ("feet", "skate", "steps")}
    assert set(PRESETS) == {"seed", "off"}


@pytest.mark.parametrize(
    "given, match",
    [
        (
            {"off": ["collision"], "msdi.weights.lambda_collision": 3.0},
            "off sets msdi.weights.lambda_collision = 0.0, but .* is given as 3.0",
        ),
        ({"off": ["collision"], "prior_only": True}, "prior_only skips the optimisation"),
        ({"off": ["colision"]}, "no loss term 'colision'"),
        ({"off": "collision"}, "off: expected a list"),
        ({"off": [{}]}, "off: expected a list of loss terms"),
        ({"msdi": 5, "msdi.iterations": 3}, "msdi: given as 5 and as 'msdi.iterations'"),
        ({"msdi.iterations": 3, "msdi": 5}, "msdi: given as 5 and by its own keys"),
        ({"seed": -1}, "seed"),
    ],
)
def test_contradicting_or_bad_presets_are_one_line_errors(given, match):
    from mi_msdi.pipeline.generate import GenerateOptions

    with pytest.raises(ConfigError, match=match):
        merge(GenerateOptions("walk"), given, "jobs.jsonl:2")


def test_the_command_line_reports_a_contradiction_as_a_user_error(capsys):
    from mi_msdi.cli import main

    assert (
        main(
            [
                "generate",
                "walk",
                "--no-collision",
                "--msdi.weights.lambda-collision",
                "3",
                "--out",
                "/nonexistent/never",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "off sets msdi.weights.lambda_collision" in err[0]
    assert json.dumps(err)  # one plain line
