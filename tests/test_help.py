"""Every flag of every ``pbss`` subcommand (the engine's and the plugins') says what it does and its
default; argparse errors are one clean line; a mistyped command gets a suggestion."""

from __future__ import annotations

import argparse

import pytest

from pbss_engine.cli import _plugins, build_parser, did_you_mean, main

NO_VALUE = (argparse._StoreTrueAction, argparse._StoreFalseAction, argparse._StoreConstAction,
            argparse._CountAction, argparse._HelpAction, argparse._VersionAction)


def _walk(parser: argparse.ArgumentParser, prog: str) -> list[tuple[str, argparse.Action]]:
    out: list[tuple[str, argparse.Action]] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.extend(_walk(sub, f"{prog} {name}"))
        else:
            out.append((prog, action))
    return out


def _commands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


PARSER = build_parser(_plugins())


def test_the_walk_sees_the_plugin_commands() -> None:
    names = set(_commands(PARSER))
    assert {"run", "sample", "batch", "eval", "rescore", "demo", "grippers", "prepare"} <= names
    pytest.importorskip("pbss_viz")
    assert {"view", "video"} <= names


def test_every_flag_has_help_naming_its_default() -> None:
    missing, no_default = [], []
    for prog, action in _walk(PARSER, "pbss"):
        if isinstance(action, (argparse._HelpAction, argparse._VersionAction)) and action.help:
            continue
        name = "/".join(action.option_strings) or action.dest
        if not action.help or action.help == argparse.SUPPRESS or not action.help.strip():
            missing.append(f"{prog} {name}")
            continue
        takes_value = action.option_strings and not isinstance(action, NO_VALUE)
        if takes_value and not action.required and "default" not in action.help:
            no_default.append(f"{prog} {name}: {action.help}")
    assert not missing, "flags without help:\n" + "\n".join(missing)
    assert not no_default, "flags whose help does not name the default:\n" + "\n".join(no_default)


def test_every_command_has_a_description() -> None:
    bare = [name for name, sub in _commands(PARSER).items() if not sub.description]
    assert not bare, f"commands without a description (pbss <cmd> --help shows none): {bare}"


def test_material_lists_its_presets() -> None:
    from pbss_engine.mesh.load import MATERIALS

    run = _commands(PARSER)["run"]
    material = next(a for a in run._actions if "--material" in a.option_strings)
    assert all(name in (material.help or "") for name in MATERIALS)


def test_a_mistyped_command_gets_a_suggestion(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["runn"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "did you mean 'run'?" in err and "  " not in err
    assert err.startswith("pbss: error: ") and err.rstrip().endswith("(see pbss --help)")


def test_argparse_errors_are_one_line_without_double_spaces(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["run", "--samples", "many"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err == "pbss: error: argument --samples: invalid int value: 'many' (see pbss run --help)\n"


def test_did_you_mean_leaves_other_messages_alone() -> None:
    msg = "argument --mode: invalid choice: 'zzz' (choose from 'hst', 'hmt')"
    assert did_you_mean(msg) == msg
    assert did_you_mean("argument --x: expected one argument") == "argument --x: expected one argument"
    assert "did you mean 'batch'" in did_you_mean("argument COMMAND: invalid choice: 'bach' (choose from 'run', 'batch')")
