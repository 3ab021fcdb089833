"""The typer application object every command module registers on."""

from __future__ import annotations

import typer

app = typer.Typer(
    name="locodata",
    help="Cross-robot quadruped locomotion demonstrations: collect, compose, convert, train, eval.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
