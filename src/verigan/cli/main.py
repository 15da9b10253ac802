"""The ``verigan`` command: a lazy registry of subcommands and one error wrapper.

Each subcommand lives in its own module exposing ``cli`` (a click command or group) and is imported only when
run, so ``verigan --help`` stays fast (no torch). Known errors become one line and exit code 2; ``--debug``
shows the traceback.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import click

from verigan._errors import VeriganError
from verigan.cli._options import join_variadic

EXIT_OK = 0
EXIT_ERROR = 2
EXIT_INTERRUPTED = 130
EXIT_BUG = 3

COMMANDS: dict[str, tuple[str, str]] = {
    "net": ("verigan.cli.net", "Inspect, evaluate, convert and compose networks (NNet, ONNX, PyTorch)."),
    "bounds": ("verigan.cli.bounds", "Certified per-cell control bounds over a state grid."),
    "reach": ("verigan.cli.reach", "Closed-loop reachability: P1 safe map and P2 reachable sets."),
    "dataset": ("verigan.cli.dataset", "Render a training dataset of runway observations (HDF5)."),
    "render": ("verigan.cli.render", "Render 8x16 observations for states from a CSV file."),
    "train": ("verigan.cli.train", "Train the controller, the conditional GAN and the MLP generators."),
    "recall": ("verigan.cli.recall", "Certified nearest-generated-image distances and recall curves."),
    "simulate": ("verigan.cli.simulate", "Closed-loop trajectories on rendered vs generated images."),
    "verify": ("verigan.cli.verify", "Decide VNN-LIB properties of ONNX networks (VNN-COMP instances)."),
    "run": ("verigan.cli.run", "The whole pipeline on a problem, with an HTML report."),
}


def _available(name: str) -> bool:
    return importlib.util.find_spec(COMMANDS[name][0]) is not None


class LazyGroup(click.Group):
    """A group whose subcommands are imported on first use."""

    def list_commands(self, ctx):
        return [name for name in COMMANDS if _available(name)]

    def get_command(self, ctx, cmd_name):
        if cmd_name not in COMMANDS or not _available(cmd_name):
            return None
        module = importlib.import_module(COMMANDS[cmd_name][0])
        return module.cli

    def format_commands(self, ctx, formatter):
        rows = [(name, COMMANDS[name][1]) for name in self.list_commands(ctx)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show the full traceback on errors.")
@click.version_option(package_name="verigan")
@click.pass_context
def app(ctx, debug):
    """verigan: formal closed-loop safety guarantees for image-based neural-network controllers."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def main(argv=None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = join_variadic(sys.argv[1:] if argv is None else list(argv))
    debug = "--debug" in argv
    try:
        app.main(args=argv, prog_name="verigan", standalone_mode=False)
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.ClickException as e:
        e.show()
        return EXIT_ERROR
    except click.exceptions.Abort:
        click.echo("verigan: interrupted", err=True)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        click.echo("verigan: interrupted (finished work is kept; rerun to resume)", err=True)
        return EXIT_INTERRUPTED
    except VeriganError as e:
        if debug:
            raise
        click.echo(f"verigan: error: {e}", err=True)
        if e.hint:
            click.echo(f"hint: {e.hint}", err=True)
        return EXIT_ERROR
    except Exception as e:  # a bug: say so in one line, traceback only with --debug
        if debug:
            raise
        click.echo(f"verigan: internal error: {type(e).__name__}: {e} (rerun with --debug)", err=True)
        return EXIT_BUG
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
