"""Pairing two topics' messages by their exact stamp (ROS-free; attention_node, detector_node).

One topic's messages are the reference (the attention map of a panorama, the camera stamps of
a panorama): each one is kept for `keep_s` of stamp time, so that a message of the other topic
sent again with the same stamp (the simulator's lockstep re-sends a lost step) finds it again.
The other topic's messages wait for their reference and are handed out once, when it comes.
Both sides forget what is older than `keep_s` before the newest stamp seen, and at most
`max_waiting` messages wait (the newest), so a reference that never comes costs bounded memory.
"""

from __future__ import annotations

from typing import Any


class StampPairs:
    def __init__(self, keep_s: float = 2.0, max_waiting: int = 30) -> None:
        self.keep_ns = int(round(keep_s * 1e9))
        self.max_waiting = int(max_waiting)
        self.references: dict[int, Any] = {}
        self.waiting: dict[int, Any] = {}
        self.newest_ns = -1

    def add_reference(self, stamp_ns: int, reference: Any) -> Any | None:
        """Keep `reference`; the message that waited for it (None: none did)."""
        self.references[stamp_ns] = reference
        self._forget_old(stamp_ns)
        return self.waiting.pop(stamp_ns, None)

    def add_waiting(self, stamp_ns: int, message: Any) -> Any | None:
        """The reference of `message`'s stamp if it came already (the message is then done),
        else None and the message waits for it."""
        self._forget_old(stamp_ns)
        if stamp_ns in self.references:
            return self.references[stamp_ns]
        self.waiting[stamp_ns] = message
        for old in sorted(self.waiting)[:-self.max_waiting]:
            del self.waiting[old]
        return None

    def oldest_waiting_age_s(self) -> float:
        """How far (stamp time, s) the oldest waiting message lies behind the newest stamp seen;
        0 when none waits."""
        return (self.newest_ns - min(self.waiting)) * 1e-9 if self.waiting else 0.0

    def _forget_old(self, stamp_ns: int) -> None:
        if stamp_ns < self.newest_ns - self.keep_ns:
            # the clock went back (a bag played again): what is kept belongs to the old run
            self.references.clear()
            self.waiting.clear()
            self.newest_ns = stamp_ns
        self.newest_ns = max(self.newest_ns, stamp_ns)
        for kept in (self.references, self.waiting):
            for old in [s for s in kept if s < self.newest_ns - self.keep_ns]:
                del kept[old]
