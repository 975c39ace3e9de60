"""STATUSTEXT for operators: long texts split into MAVLink 2 chunks, and a rate limit on the
announcements of a state that flips (the monitor's "NN engaged" / "NN disengaged").

Chunking (MAVLink 2 STATUSTEXT ``id`` / ``chunk_seq``): a text of at most 50 UTF-8 bytes is one
message with id 0; a longer one is sent as 50-byte chunks sharing a non-zero id, chunk_seq 0, 1, ...,
the last chunk shorter than 50 bytes (NUL-padded on the wire), or an empty one when the text is a
multiple of 50 bytes, so that receivers (QGroundControl, MAVSDK) know where it ends. The split is on
bytes, as the field is a char array: a receiver that joins the chunks before decoding gets the text
back whole. At most :data:`MAX_CHUNKS` chunks; a longer text is cut, ending in "...".

Rate limit (:class:`TransitionLimiter`): on a marginal level set the monitor can switch the NN on and
off many times a minute, and each STATUSTEXT is a pop-up in a ground station. The first announcement
of such a state goes out at once; later ones at most one per ``holdoff_s`` of the owner's clock, the
latest state winning: when the hold-off ends, the held announcement is sent if its state differs from
the one last told (with how many changes it sums up), and dropped if the operator already has it.
Every transition still reaches the flight log, which the loop writes before announcing.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

__all__ = ["TEXT_BYTES", "MAX_CHUNKS", "statustext_chunks", "TransitionLimiter"]

TEXT_BYTES = 50  # STATUSTEXT.text
MAX_CHUNKS = 8  # 400 bytes: any reason the service gives, without flooding the link
_CUT_MARK = b"..."

# announcements of a flipping state: (key, state) from the monitor's texts (rossgc_mav.flight.monitor)
_TRANSITION = re.compile(r"^(NN) (engaged|disengaged)\b")


def statustext_chunks(text: str) -> list[bytes]:
    """The ``text`` fields of the STATUSTEXT messages that carry ``text`` (see the module docstring):
    one element when it fits, else the chunks in order, the last shorter than 50 bytes."""
    data = text.encode("utf-8", "replace")
    if len(data) <= TEXT_BYTES:
        return [data]
    limit = MAX_CHUNKS * TEXT_BYTES - 1  # the last chunk must stay shorter than 50
    if len(data) > limit:
        data = data[:limit - len(_CUT_MARK)] + _CUT_MARK
    return [data[i:i + TEXT_BYTES] for i in range(0, len(data) + 1, TEXT_BYTES)]


@dataclass
class _Key:
    """What one flipping state's operator has been told, and what is held back."""
    told_state: str | None = None
    told_at_s: float | None = None
    held: tuple[str, int, str] | None = None  # (text, severity, state) of the latest held announcement
    changes: int = 0  # transitions since the last one told


class TransitionLimiter:
    """Parameters
    ----------
    holdoff_s : least time between two announcements of one state [s, the owner's clock].
    """

    def __init__(self, holdoff_s: float = 5.0):
        if not holdoff_s >= 0.0:
            raise ValueError(f"holdoff_s must be >= 0, found {holdoff_s}")
        self.holdoff_s = holdoff_s
        self._keys: dict[str, _Key] = {}
        self.dropped = 0  # held announcements never sent (the latest state was the one told)

    def offer(self, text: str, severity: int, now: float) -> list[tuple[str, int]]:
        """What to send now for an announcement at clock time ``now`` [s]: ``[(text, severity)]`` for
        any text that is not a flipping state's, else what :meth:`due` gives once this one is held."""
        m = _TRANSITION.match(text)
        if m is None:
            return [(text, severity)]
        key = self._keys.setdefault(m.group(1), _Key())
        key.held, key.changes = (text, severity, m.group(2)), key.changes + 1
        return self._release(key, now)

    def due(self, now: float) -> list[tuple[str, int]]:
        """Held announcements whose hold-off has ended at ``now`` [s] (call it every step)."""
        return [msg for key in self._keys.values() if key.held is not None for msg in self._release(key, now)]

    def _release(self, key: _Key, now: float) -> list[tuple[str, int]]:
        if key.told_at_s is not None and now - key.told_at_s < self.holdoff_s:
            return []
        text, severity, state = key.held
        changes, key.held, key.changes = key.changes, None, 0
        if state == key.told_state:  # the operator's view is already the latest state
            self.dropped += 1
            return []
        key.told_state, key.told_at_s = state, now
        return [(text if changes == 1 else f"{text} ({changes} changes since the last report)", severity)]
