"""``wam-data``: subcommands register themselves (every module of data.commands with register())."""

import argparse
import sys
import types

import pytest

import data.cli as cli


def test_package_commands_are_discovered():
    names = set(cli.build_parser()._subparsers._group_actions[0].choices)
    assert {"collect", "dagger", "augment", "info", "validate"} <= names
    assert "advantage" not in names  # the labeller is wam-advantage's: data imports no model code


def test_a_new_command_module_registers_without_editing_the_cli(monkeypatch, capsys):
    def register(sub: argparse._SubParsersAction) -> None:
        p = sub.add_parser("hello", help="a new command")
        p.add_argument("--name", default="world")
        p.set_defaults(func=lambda a: print(f"hello {a.name}") or 0)

    module = types.ModuleType("data.commands.zz_hello")
    module.register = register
    monkeypatch.setitem(sys.modules, "data.commands.zz_hello", module)
    real = cli.pkgutil.iter_modules
    extra = types.SimpleNamespace(name="zz_hello")
    monkeypatch.setattr(cli.pkgutil, "iter_modules", lambda path: [*real(path), extra])
    assert cli.main(["hello", "--name", "wam"]) == 0
    assert capsys.readouterr().out.strip() == "hello wam"
    with pytest.raises(SystemExit):
        cli.main(["no-such-command"])
