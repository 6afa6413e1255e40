"""The flags shared by the scripts that play a world (usvhunt_sb3.cli)."""

from __future__ import annotations

import argparse

import pytest

from usvhunt_sb3.cli import add_guard_arguments, add_world_arguments, parse_world_and_guard


def _parse(argv: list[str]) -> dict:
    parser = argparse.ArgumentParser(prog="tool")
    parser.add_argument("--failures", type=int, default=0)
    add_world_arguments(parser)
    add_guard_arguments(parser)
    args = parser.parse_args(argv)
    return parse_world_and_guard(parser, args, {"max_failures": "--failures"}), args


def test_world_and_guard_flags_parse():
    env_kwargs, args = _parse(["--env-kwargs", "evader_memory=true", "d_obs=600", "--guard", "150"])
    assert env_kwargs == {"evader_memory": True, "d_obs": 600}
    assert (args.guard, args.guard_horizon, args.guard_sparse) == (150.0, 0.0, None)
    env_kwargs, args = _parse(["--guard", "150", "--guard-sparse", "50:10:11"])
    assert env_kwargs == {} and tuple(args.guard_sparse) == (50.0, 10.0, 11)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--env-kwargs", "max_failures=3"], "--env-kwargs max_failures: set it with --failures"),
        (["--env-kwargs", "d_obs"], "--env-kwargs: "),
        (["--guard", "-5"], "guard"),
        (["--guard-horizon", "5"], "--guard-horizon"),
        (["--guard", "150", "--guard-sparse", "50:10"], "--guard-sparse"),
    ],
)
def test_bad_flags_exit_with_a_message_that_names_them(argv, message, capsys):
    with pytest.raises(SystemExit) as exc:
        _parse(argv)
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_guard_without_a_learned_model_is_refused(capsys):
    parser = argparse.ArgumentParser(prog="tool")
    add_world_arguments(parser)
    add_guard_arguments(parser)
    args = parser.parse_args(["--guard", "150"])
    with pytest.raises(SystemExit) as exc:
        parse_world_and_guard(parser, args, {}, learned=False)
    assert exc.value.code == 2 and "--guard applies to learned models only" in capsys.readouterr().err
    assert parse_world_and_guard(parser, parser.parse_args([]), {}, learned=False) == {}  # no guard: fine
