"""Every command with ``--workers`` uses, by default, the cores this process may use, and says so in --help."""

import importlib

import click

from verigan._parallel import available_cores
from verigan.cli.main import COMMANDS, main


def _commands(name: str, command: click.Command):
    yield name, command
    if isinstance(command, click.Group):
        for sub, child in command.commands.items():
            yield from _commands(f"{name} {sub}", child)


def _workers_options() -> dict[str, click.Option]:
    found = {}
    for name, (module, _) in COMMANDS.items():
        for path, command in _commands(name, importlib.import_module(module).cli):
            for param in command.params:
                if isinstance(param, click.Option) and "--workers" in param.opts:
                    found[path] = param
    return found


def test_every_workers_option_defaults_to_the_available_cores(capsys):
    found = _workers_options()
    assert {"bounds", "recall", "run"} <= found.keys()
    for path, param in found.items():
        assert param.get_default(click.Context(click.Command(path))) == available_cores(), path
        assert main([*path.split(), "--help"]) == 0
        help_text = " ".join(capsys.readouterr().out.split())
        assert f"the cores this process may use, {available_cores()} here" in help_text, path
