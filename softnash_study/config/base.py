"""The strict base of the procedure blocks' models (participant_info, familiarization, breaks).

The one base of every protocol model lives in :mod:`softnash_study.config.protocol_base`;
these are its public names for the blocks in their own modules.
"""

from softnash_study.config.protocol_base import _is_numeric as is_numeric
from softnash_study.config.protocol_base import _Model as StrictModel
from softnash_study.config.protocol_base import _no_bools as refuse_bools

__all__ = ["StrictModel", "is_numeric", "refuse_bools"]
