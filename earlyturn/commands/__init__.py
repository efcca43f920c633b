"""Verbs of the ``earlyturn`` command, one module per group (see :mod:`earlyturn.cli`)."""
