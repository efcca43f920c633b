"""The ``earlyturn`` command line.

Each group of verbs lives in its own module under :mod:`earlyturn.commands`
and adds itself to the one :data:`app` through a ``register(app)`` function:

- ``earlyturn.commands.data``: ``simulate``, ``segment``, ``info``
- ``earlyturn.commands.experiments``: ``run``, ``evaluate``, ``reproduce``, ``replay``
- ``earlyturn.commands.live``: ``live``, ``stream-sim``
- ``earlyturn.commands.detect``: ``detect``

Every verb reports the user's errors the same way: an
:class:`~earlyturn.errors.EarlyturnError` or a
:class:`~predictors.exceptions.PredictorError` (:data:`earlyturn.errors.USER_ERRORS`)
that escapes it becomes one line ``error: <message>`` on stderr and exit
status 2 (:func:`exit_2_on_user_errors`), whatever the verb caught itself.
"""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from typing import Any

import typer

from earlyturn.errors import USER_ERRORS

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
    "earlyturn.commands.detect",
)



def _reporting(callback: Callable[..., Any]) -> Callable[..., Any]:
    @functools.wraps(callback)   # typer reads the options from the wrapped signature
    def command(*args: Any, **kwargs: Any) -> Any:
        try:
            return callback(*args, **kwargs)
        except USER_ERRORS as exc:
            # one line, not wrapped, no markup (messages name paths), as every verb's own
            typer.secho(f"error: {' '.join(str(exc).split())}", err=True, fg=typer.colors.RED)
            raise typer.Exit(code=2) from None

    command.__earlyturn_reporting__ = True  # type: ignore[attr-defined]
    return command


def exit_2_on_user_errors(typer_app: typer.Typer) -> typer.Typer:
    """Make every command of ``typer_app`` turn a user error into ``error: ...`` and exit 2.

    A user error is any of :data:`earlyturn.errors.USER_ERRORS` (the
    application's :class:`~earlyturn.errors.EarlyturnError` and the
    predictors' :class:`~predictors.exceptions.PredictorError`). Applied once
    to :data:`app`, after every command module registered its verbs; a
    command already wrapped is left as it is.
    """
    for info in typer_app.registered_commands:
        if info.callback is not None and not getattr(info.callback, "__earlyturn_reporting__", False):
            info.callback = _reporting(info.callback)
    return typer_app


for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)
exit_2_on_user_errors(app)


def main() -> None:
    """Entry point of the ``earlyturn`` script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
