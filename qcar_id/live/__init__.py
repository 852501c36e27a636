"""Live estimation on a running rig (``qcar-id live``) and a record replayed as one (``replay``).

* :mod:`.wire` -- the packet layouts (binary little-endian, CSV text), addresses, channels.
* :mod:`.faults` -- what a run counts (:class:`LiveSummary`), processing-time percentiles.
* :mod:`.loop` -- the loop (:func:`run_live`): one estimator step per sample, the lost-sample
  step (:class:`Stepper`), the chunked log (:class:`LiveLog`).
* :mod:`.replay` -- :func:`replay_record`, with loss, jitter, malformed packets, a NaN
  burst and a pause on request.
* :mod:`.session` -- :func:`live` and :func:`replay`, the commands' library calls.

See docs/cli/live.md.
"""

from .faults import LiveSummary
from .loop import LiveLog, Stepper, run_live
from .replay import ReplaySummary, replay_record
from .session import live, replay
from .wire import WireFormat

__all__ = ["LiveLog", "LiveSummary", "ReplaySummary", "Stepper", "WireFormat", "live", "replay",
           "replay_record", "run_live"]
