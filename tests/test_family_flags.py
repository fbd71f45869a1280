"""Every flag of ``run`` and ``sweep`` belongs to the learners it applies to (issue 43): a flag of one family's
``--help`` group given with the other family's task is refused in one line naming it, before any work."""

import argparse

import pytest

from birl_jax.cli import build_parser, main
from birl_jax.cli.learning import PARTICLE_GROUP, SIGNALS_GROUP

TASKS = {PARTICLE_GROUP: ["--task", "gridworld:3", "--signals", "synthetic:d=2"],  # flags a world task ignores
         SIGNALS_GROUP: ["--task", "chain"]}
READ_BY_BOTH = {"--batch-runs"}  # RunConfig's, by design: runs vectorised together, in either learner
TOLD_APART = {"--strategy", "--strategies"}  # a world task refuses them itself, pointing at --planner(s)


def _flags(command: str) -> list[tuple[str, str, argparse.Action]]:
    """``(flag, its group's title, action)`` of every grouped option of ``command``."""
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return [(action.option_strings[0], group.title, action) for group in sub._action_groups
            if group.title in TASKS for action in group._group_actions]


def _value(action: argparse.Action) -> list[str]:
    """A value the flag's type accepts (none for a switch)."""
    if isinstance(action, argparse._StoreTrueAction):
        return []
    for text in ("1", "0.5", "x"):
        try:
            (action.type or str)(text)
        except (ValueError, TypeError, argparse.ArgumentTypeError):
            continue
        return [text]
    raise AssertionError(f"no value for {action.option_strings[0]}")


CASES = [(command, flag, group, action) for command in ("run", "sweep") for flag, group, action in _flags(command)
         if flag not in READ_BY_BOTH]


def test_both_groups_have_flags():
    groups = {(command, group) for command, _, group, _ in CASES}
    assert groups == {(c, g) for c in ("run", "sweep") for g in TASKS}
    assert len(CASES) > 60
    assert all(flag in {f for f, _, _ in _flags(c)} for c in ("run", "sweep") for flag in READ_BY_BOTH)


@pytest.mark.parametrize("command, flag, group, action", CASES, ids=[f"{c} {f}" for c, f, _, _ in CASES])
def test_a_flag_of_the_other_family_is_refused_naming_it(tmp_path, capsys, command, flag, group, action):
    out = ["--out", str(tmp_path / "sweep")] if command == "sweep" else []
    status = main([command, *TASKS[group], "--steps", "5", *out, flag, *_value(action)])
    err = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    assert status == 2 and len(err) == 1, err
    if flag in TOLD_APART:
        assert "driven by --planner" in err[0], err
    else:
        assert err[0].endswith(f"{flag}: an option of {group}, not used by the "
                               f"{'signals' if group == PARTICLE_GROUP else 'particle'} learner that "
                               f"--task {TASKS[group][1]} runs; drop it"), err
    assert not (tmp_path / "sweep").exists()


def test_a_zero_is_a_value_given(capsys):
    assert main(["run", "--task", "chain", "--calibration", "0"]) == 2
    assert "--calibration: an option of the signals learner" in capsys.readouterr().err


def test_the_config_file_is_held_to_the_same_rule(tmp_path, capsys):
    config = tmp_path / "run.toml"
    config.write_text('n_reward = 50\n')
    assert main(["run", "--task", "gridworld:3", "--signals", "synthetic:d=2", "--config", str(config)]) == 2
    assert "--n-reward: an option of the particle learner" in capsys.readouterr().err
