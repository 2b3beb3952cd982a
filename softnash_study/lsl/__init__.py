"""Lab Streaming Layer: servo samples and trial markers out, external streams (EMG, EEG, eye tracking) in.

Optional (extra ``lsl``: pylsl, which ships liblsl in its wheel).  Nothing here is
imported unless a session asks for LSL.  See docs/lsl.md.
"""

from softnash_study.lsl.recorder import ExternalTrialData, StreamSpec
from softnash_study.lsl.service import LslStreams, LslUnavailable, StreamsNotFound

__all__ = ["ExternalTrialData", "LslStreams", "LslUnavailable", "StreamSpec", "StreamsNotFound"]
