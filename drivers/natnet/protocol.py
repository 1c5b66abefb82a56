"""NatNet wire format: decode and encode every message of bitstreams 2.5 to 4.2.

All fields are little-endian and packed; every packet is ``u16 message id, u16 payload length``
followed by the payload (``../shared/reference/protocols.md`` §1).  This module gathers the
vocabulary (:mod:`.messages`), the decoder (:mod:`.decode`: any malformed input raises
:class:`~coach_live.errors.DecodeError` and nothing else) and the encoder (:mod:`.encode`,
which reproduces Motive's packets byte for byte), so callers write ``protocol.decode(...)``.
"""

from __future__ import annotations

from .decode import decode, decode_frame, decode_modeldef, decode_serverinfo, header, parse_version  # noqa: F401
from .encode import (encode_echo_request, encode_echo_response, encode_empty, encode_frame,  # noqa: F401
                     encode_modeldef, encode_request, encode_response, encode_sender, encode_serverinfo,
                     packet)
from .messages import *  # noqa: F401,F403
