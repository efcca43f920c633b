"""Live fusion over Lab Streaming Layer: sensor streams in, one belief per frame out.

``earlyturn live --models DIR`` is the operating-room component of the paper's
system (Zhou & Wachs, section III): it resolves one LSL inlet per stream of the
model's sensors, cuts frames at the model's frame rate *by timestamp* with the
recordings' own :class:`~earlyturn.data.framing.FrameAligner` (so that live
equals replay), runs the model's per-frame step and publishes one sample per
frame on an LSL outlet that the robot reads. The model is a continuous
detector (:class:`~earlyturn.continuous.ContinuousFusion`, any sensors and
frame rate, its act-now trigger on the outlet) or the paper's segment fusion
model (its three sensors' device streams, :data:`~earlyturn.data.channels.STREAMS`,
20 Hz). The user's page, with the emission
(latency and lateness) policy, is ``docs/live.md``.

The modules, each importing only those above it:

- :mod:`~earlyturn.live.config`: :class:`LiveConfig` (the ``[live]`` table),
  :class:`StreamSelector`, :class:`LiveError`. No pylsl.
- :mod:`~earlyturn.live.lsl`: the pylsl side: :func:`import_pylsl` (loopback
  by default), stream headers and channel selection, the inlets, the outlets,
  resolving.
- :mod:`~earlyturn.live.engine`: :class:`LiveFusion`, the per-frame engine,
  given samples and the time; it knows nothing of LSL.
- :mod:`~earlyturn.live.session`: :class:`LiveSession`, inlets -> engine ->
  outlet, missing and stalled streams, the XDF record.
- :mod:`~earlyturn.live.sim`: :class:`StreamSim`, the stream simulator behind
  ``earlyturn stream-sim``.

``earlyturn.live`` re-exports every public name that the former modules
``earlyturn/live.py`` and ``earlyturn/live_sim.py`` had, so ``from earlyturn.live
import X`` keeps working; ``earlyturn.live_sim`` is a deprecated alias of
:mod:`earlyturn.live.sim` (it warns).
"""

from earlyturn.live.config import OUTPUT_NAME, LiveConfig, LiveError, StreamSelector
from earlyturn.live.engine import (
    FUTURE_HORIZON,
    REQUEST,
    SLOW_LOOKAHEAD,
    LiveFrame,
    LiveFusion,
    load_model,
    lookahead,
    model_streams,
    output_labels,
)
from earlyturn.live.lsl import (
    LOOPBACK_CONFIG,
    SIM_DESC,
    import_pylsl,
    select_channels,
    stream_labels,
    unique_suffix,
)
from earlyturn.live.session import LiveSession, LiveSummary, iter_frames
from earlyturn.live.sim import (
    DEFAULT_CHUNKS,
    FramedPlayback,
    SimLog,
    StreamSim,
    framed_playback,
    load_for_streaming,
    stream_recording,
)

__all__ = [
    "LOOPBACK_CONFIG", "OUTPUT_NAME", "LiveError", "import_pylsl", "StreamSelector",
    "LiveConfig", "LiveFrame", "LiveFusion", "LiveSession", "LiveSummary", "select_channels",
    "output_labels", "stream_labels", "FUTURE_HORIZON",
    # public before, outside __all__
    "SIM_DESC", "SLOW_LOOKAHEAD", "lookahead", "unique_suffix", "iter_frames",
    # earlyturn.live_sim's
    "SimLog", "DEFAULT_CHUNKS", "load_for_streaming", "stream_recording", "StreamSim",
    # the one engine for continuous detectors (issue 13)
    "REQUEST", "load_model", "model_streams", "FramedPlayback", "framed_playback",
]
