"""The ``dexfactory`` command: the library's local commands (``dexfactory.cli``: demo, pictures, training,
evaluation, store-init) and the groups that drive a running server through the SDK (``dexfactory_cli.groups``:
jobs, datasets, policies, bc-runs, evaluations). It sits on top of both: the core library imports no SDK."""

import typer
from dexfactory import cli

from dexfactory_cli.groups import register

app = typer.Typer(add_completion=False, no_args_is_help=True, help=cli.app.info.help)
app.add_typer(cli.app)  # the local commands, at the top level
register(app)

__all__ = ["app"]
