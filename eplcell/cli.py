"""The `eplcell` command: one click group; each command lives in its own module.

A command module exposes a click command (or group) named `command`; it is imported only when
that command runs, so `eplcell --help` stays fast and one broken module cannot take down the rest.
"""
from __future__ import annotations

import importlib
import sys

import click

#: command name -> module that defines `command`
COMMANDS: dict[str, str] = {
    "bench": "eplcell.commands.bench",
    "up": "eplcell.commands.up",
    "latency": "eplcell.commands.latency",
    "xdd": "eplcell.commands.xdd",
    "sdo": "eplcell.commands.sdo",
    "node": "eplcell.commands.node",
    "ldsi": "eplcell.commands.ldsi",
    "button": "eplcell.commands.button",
    "record": "eplcell.commands.record",
    "fault": "eplcell.commands.fault",
    "compare": "eplcell.commands.compare",
    "cdc": "eplcell.commands.cdc",
}


class LazyGroup(click.Group):
    """A group whose subcommands are the ``command`` of modules imported when they run."""

    #: subcommand name -> module defining ``command``
    modules: dict[str, str] = COMMANDS

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(self.modules)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        module = self.modules.get(name)
        return importlib.import_module(module).command if module else None


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="eplcell")
def cli() -> None:
    """Emulated POWERLINK cell with an event-based camera."""


def main() -> None:
    """Entry point: errors are one line on stderr and a non-zero exit, never a traceback."""
    try:
        rv = cli(standalone_mode=False)
    except click.exceptions.NoArgsIsHelpError as exc:  # plain `eplcell`: the help
        click.echo(exc.format_message())
        sys.exit(0)
    except click.UsageError as exc:  # bad arguments: one line, exit 2
        ctx = exc.ctx.command_path if exc.ctx else "eplcell"
        click.echo(f"{ctx}: error: {exc.format_message()}", err=True)
        sys.exit(exc.exit_code)
    except click.ClickException as exc:  # a command failed cleanly: one line, exit 1
        click.echo(f"Error: {exc.format_message()}", err=True)
        sys.exit(exc.exit_code)
    except (KeyboardInterrupt, click.Abort):
        sys.exit(130)
    sys.exit(rv if isinstance(rv, int) else 0)
