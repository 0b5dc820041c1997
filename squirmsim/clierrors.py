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
            if _no_command(e):  # `squirmsim analyze` alone: a short usage, not the whole help as an error
                click.echo(_short_usage(e.ctx), err=True)
                sys.exit(e.exit_code)
            msg = e.format_message()
            if isinstance(e, click.UsageError) and e.ctx is not None:
                msg += f" (see `{e.ctx.command_path} --help`)"
            fail(msg, e.exit_code)
        except click.Abort:
            fail("aborted", 1)
        sys.exit(rv if isinstance(rv, int) else 0)


def _no_command(e) -> bool:
    """A group called without its command (click >= 8.2 raises NoArgsIsHelpError, whose
    message is the whole help text; older click prints the help and exits 0 itself)."""
    return type(e).__name__ == "NoArgsIsHelpError" and isinstance(getattr(e, "ctx", None), click.Context)


def _short_usage(ctx: click.Context) -> str:
    names = ctx.command.list_commands(ctx) if isinstance(ctx.command, click.Group) else []
    return (
        f"{ctx.get_usage()}\n"
        + (f"Commands: {', '.join(names)}.\n" if names else "")
        + f"See `{ctx.command_path} --help`, or `{ctx.command_path} COMMAND --help`."
    )
