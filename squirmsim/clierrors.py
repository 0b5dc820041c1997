"""One error format for every command: ``squirmsim: error: ...`` on one line, exit 2.

click prints its own errors (usage errors, bad option values, `ClickException`) as a
usage block and ``Error: ...``; a group of this class prints them in the format the
simulator's own errors use, so a user (or a script) sees one kind of message.
"""

from __future__ import annotations

import sys

import click

PREFIX = "squirmsim: error: "


def fail(msg: str, status: int = 2):
    click.echo(PREFIX + msg, err=True)
    sys.exit(status)


class OneLineErrors(click.Group):
    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode, **extra)
        try:
            rv = super().main(args, prog_name, complete_var, False, **extra)
        except click.ClickException as e:
            msg = e.format_message()
            if isinstance(e, click.UsageError) and e.ctx is not None:
                msg += f" (see `{e.ctx.command_path} --help`)"
            fail(msg, e.exit_code)
        except click.Abort:
            fail("aborted", 1)
        sys.exit(rv if isinstance(rv, int) else 0)
