"""earlyturn — early turn-taking prediction for a robotic scrub nurse.

The application on top of :mod:`evidence`, :mod:`predictors` and
:mod:`context`: the operating-room simulator, recordings and dataset I/O, the
experiments of Zhou & Wachs, reports and figures, live streaming over LSL, and
the ``earlyturn`` command.
"""

__version__ = "0.1.0"
