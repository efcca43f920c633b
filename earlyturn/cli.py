"""The ``earlyturn`` command line.

Each group of verbs lives in its own module under :mod:`earlyturn.commands`
and adds itself to the one :data:`app` through a ``register(app)`` function:

- ``earlyturn.commands.data``: ``simulate``, ``segment``, ``info``
- ``earlyturn.commands.experiments``: ``run``, ``evaluate``, ``reproduce``, ``replay``
- ``earlyturn.commands.live``: ``live``, ``stream-sim``
"""

from __future__ import annotations

import importlib

import typer

app = typer.Typer(
    name="earlyturn",
    help="Early turn-taking prediction for a robotic scrub nurse (Zhou & Wachs), "
    "on Dempster-Shafer evidence fusion.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

COMMAND_MODULES = (
    "earlyturn.commands.data",
    "earlyturn.commands.experiments",
    "earlyturn.commands.live",
)

for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main() -> None:
    """Entry point of the ``earlyturn`` script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
