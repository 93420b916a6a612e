"""``wam-data``: subcommands register themselves (package modules and entry points)."""

import argparse

import pytest

import data.cli as cli


def test_package_commands_are_discovered():
    names = set(cli.build_parser()._subparsers._group_actions[0].choices)
    assert {"collect", "dagger", "augment", "info", "validate"} <= names


def test_entry_point_commands_register_without_editing_the_cli(monkeypatch, capsys):
    def register(sub: argparse._SubParsersAction) -> None:
        p = sub.add_parser("hello", help="plugin command")
        p.add_argument("--name", default="world")
        p.set_defaults(func=lambda a: print(f"hello {a.name}") or 0)

    class EP:
        def load(self):
            return register

    monkeypatch.setattr(cli, "entry_points", lambda group: [EP()] if group == cli.ENTRY_POINT_GROUP else [])
    assert cli.main(["hello", "--name", "wam"]) == 0
    assert capsys.readouterr().out.strip() == "hello wam"
    with pytest.raises(SystemExit):
        cli.main(["no-such-command"])
