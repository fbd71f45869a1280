"""One home per option: each flag's default is its config field's, shown in its help; layers resolve in order."""

import argparse

import pytest

from birl_jax.cli import build_parser, main
from birl_jax.cli.learning import run_config
from birl_jax.cli.options import dest_of, resolve
from birl_jax.experiment import RunConfig
from birl_jax.fit import FitConfig
from birl_jax.learner import LearnerConfig
from birl_jax.options import flag_of, flags_in
from birl_jax.teacher import TeacherConfig

CONFIGS = (LearnerConfig, RunConfig, TeacherConfig, FitConfig)
POSITIONALS = {"replay": ["log"], "fit": ["log"], "summary": ["d"], "plot": ["d", "--out", "x"],
               "diagnose": ["d"], "merge": ["a", "b", "--out", "x"], "simulate": ["--out", "x"],
               "rerun": ["d", "--runs", "0:1"]}


def _commands() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


@pytest.mark.parametrize("command", sorted(_commands()))
def test_every_flag_has_help_with_its_default_and_config_flags_default_to_their_field(command):
    parser = _commands()[command]
    args = parser.parse_args(POSITIONALS.get(command, []))
    defaults = getattr(args, "defaults", {})
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction) or not action.option_strings:
            continue
        assert action.help, f"{command} {action.option_strings[0]} has no help"
        if isinstance(action, argparse._StoreTrueAction):
            continue
        shown = "(required)" if action.required else "(default: "
        assert shown in action.help, f"{command} {action.option_strings[0]}: no default shown"
        flag, field = action.option_strings[0], getattr(args, "fields", {}).get(action.dest)
        if field is not None:
            assert flag == flag_of(field) and action.dest == dest_of(field)
            value = args.overrides.get(action.dest, field.default)  # a command's own default (teach's size)
            assert defaults[action.dest] == value, f"{command} {flag}"
            if field.metadata.get("shown") is None:
                text = "none" if value is None else (",".join(map(str, value)) or "none") \
                    if isinstance(value, tuple) else str(value)
                assert f"(default: {text})" in action.help, f"{command} {flag}: {action.help}"


def test_the_top_level_help_has_no_markup(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "birl-jax COMMAND --help" in out


@pytest.mark.parametrize("command", ["run", "sweep", "bench", "replay", "fit"])
def test_the_cli_config_without_flags_is_the_library_default(command):
    """No option's default is written twice: the config the CLI builds from no flags is the dataclasses'."""
    args = _commands()[command].parse_args(POSITIONALS.get(command, []))
    config = run_config(resolve(args), 7)
    assert config == RunConfig(steps=7)


def test_layers_resolve_default_then_file_then_flag(tmp_path):
    file = tmp_path / "c.toml"
    file.write_text("n_reward = 30\nprior_proposals = 0.2\n")
    parser = _commands()["run"]
    options = resolve(parser.parse_args(["--config", str(file), "--n-reward", "40"]))
    config = run_config(options, 5)
    assert (config.learner.n_reward, config.learner.prior_proposals, config.learner.table_moves) == (40, 0.2, 8)


def test_field_names_in_library_errors_become_flags():
    assert flags_in("LearnerConfig.n_reward must be an integer >= 1, got 0") == \
        "--n-reward must be an integer >= 1, got 0"
    assert flags_in("TeacherConfig.eta must be None", (TeacherConfig,)) == "--teacher-eta must be None"
    assert flags_in("FitConfig.init_eta must be > 0", (FitConfig,)) == "--init-eta must be > 0"


@pytest.mark.parametrize("cls, fields, message", [
    (TeacherConfig, {"epsilon": 1.5}, "TeacherConfig.epsilon must be in [0, 1], got 1.5"),
    (TeacherConfig, {"eta": 0.0}, "TeacherConfig.eta must be None (the hard teacher) or a number > 0, got 0.0"),
    (FitConfig, {"steps": 0}, "FitConfig.steps must be an integer >= 1, got 0"),
    (FitConfig, {"lr": "fast"}, "FitConfig.lr must be a number, got 'fast'"),
    (FitConfig, {"tol": -1.0}, "FitConfig.tol must be > 0, got -1.0"),
])
def test_configs_refuse_bad_values_naming_the_field(cls, fields, message):
    with pytest.raises(ValueError) as info:
        cls(**fields)
    assert str(info.value) == message


def test_one_default_epsilon():
    from birl_jax.options import DEFAULT_EPSILON

    assert LearnerConfig().epsilon == TeacherConfig().epsilon == RunConfig().teacher_epsilon == DEFAULT_EPSILON


def test_fit_steps_are_optimiser_steps_under_either_flag():
    parser = _commands()["fit"]
    for flag in ("--optimiser-steps", "--steps"):
        settings = resolve(parser.parse_args(["log", flag, "7"]))
        assert settings["optimiser_steps"] == 7
    from birl_jax.cli.options import config_from

    assert config_from(FitConfig, settings).steps == 7


def test_teach_names_its_flags(tmp_path, capsys):
    assert main(["teach", "--strategy", "clever", "--log", str(tmp_path / "t.jsonl")]) == 2
    assert "--strategy must be one of active, random, got 'clever'" in capsys.readouterr().err
    assert not (tmp_path / "t.jsonl").exists()


def test_simulate_names_the_teacher_flags(tmp_path, capsys):
    assert main(["simulate", "--teacher-eta", "-1", "--out", str(tmp_path / "s.jsonl")]) == 2
    assert "--teacher-eta must be None (the hard teacher) or a number > 0, got -1.0" in capsys.readouterr().err


def test_fit_flags_are_checked_before_the_log_is_read(tmp_path, capsys):
    missing = str(tmp_path / "missing.jsonl")
    for command in ("fit", "replay"):
        assert main([command, missing, "--lr", "-1"]) == 2
        err = capsys.readouterr().err
        assert "--lr must be > 0, got -1.0" in err and "missing.jsonl" not in err


def test_the_parser_and_its_refusals_import_no_jax():
    """``--help`` and a bad flag answer before JAX is imported (it takes 1-2 s alone, 20-40 s on a loaded
    machine): the option homes (``birl_jax.configs``) and the parser import no JAX, nor does a refused value."""
    import subprocess
    import sys

    script = ("import sys\nfrom birl_jax.cli import main\n"
              "for argv in (['run', '--bogus'], ['sweep', '--n-reward', 'x'], ['run', '--profile', '9'], "
              "['run', '--epsilon', 'nan'], ['simulate', '--teacher-eta', '-1', '--out', 'x'], ['--help']):\n"
              "    try:\n        main(argv)\n    except SystemExit:\n        pass\n"
              "assert 'jax' not in sys.modules, sorted(m for m in sys.modules if m.startswith('birl_jax'))\n")
    import os

    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}  # as a user's
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr[-2000:]


def test_the_implementations_have_exactly_the_names_their_options_allow():
    """The option homes name what each field allows; each implementation's table has exactly those names."""
    from birl_jax import acquisition, configs, particles, tasks

    assert tuple(acquisition.CRITERIA) == configs.CRITERIA
    assert tuple(particles.RESAMPLING_SCHEMES) == configs.RESAMPLINGS
    assert tuple(tasks._FACTORIES) == configs.TASK_NAMES
    for cls in (configs.LearnerConfig, configs.RunConfig, configs.TeacherConfig, configs.FitConfig,
                configs.SignalsConfig, configs.TeachOptions):  # one class, re-exported by its usual home
        assert cls.__module__ == "birl_jax.configs"
    from birl_jax.experiment import RunConfig as run_config
    from birl_jax.learner import LearnerConfig as learner_config
    from birl_jax.signals.session import SignalsConfig as signals_config
    from birl_jax.teach import TeachOptions as teach_options

    assert (learner_config, run_config, signals_config, teach_options) == (
        configs.LearnerConfig, configs.RunConfig, configs.SignalsConfig, configs.TeachOptions)


def test_every_option_of_every_command_shows_its_default():
    """Every command's options go through ``Command``: each value-taking option's help ends with its default
    (or says it is required), and argparse's own default is None (the one default is ``resolve``'s)."""
    import argparse

    from birl_jax.cli.main import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    missing = []
    for name, command in commands.items():
        for action in command._actions:
            if not action.option_strings or isinstance(action, (argparse._HelpAction, argparse._StoreTrueAction)):
                continue
            if not ("(default: " in action.help or "(required)" in action.help) or action.default is not None:
                missing.append(f"{name} {action.option_strings[0]}")
    assert missing == []
