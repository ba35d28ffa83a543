"""Control ticks at a fixed rate on a clock that jumps (sim time in lockstep).

A ROS timer on sim time can miss a tick when /clock lands a nanosecond before the
timer's due time (the sim's stamps are rounded, the timer's period truncated), and a
missed tick stalls a lockstep simulation.  This schedule puts tick n at
round(n * 1e9 / rate_hz) ns, exactly how the simulator rounds its step stamps, and
reports every tick the clock has reached, so nothing is missed or doubled.
"""

from __future__ import annotations


class TickSchedule:
    """Ticks at round(n * 1e9 / rate_hz) ns of some clock, n = 0, 1, 2, ..."""

    def __init__(self, rate_hz: float, tolerance_ns: int = 1000) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be positive, got {rate_hz}")
        self.rate_hz = float(rate_hz)
        self.tolerance_ns = int(tolerance_ns)
        self.next_index: int | None = None

    def tick_ns(self, index: int) -> int:
        return int(round(index * 1e9 / self.rate_hz))

    def due(self, now_ns: int) -> int | None:
        """The latest tick time reached by now_ns that was not reported yet, else None.

        Ticks skipped over by a clock jump are dropped (one command per reached time),
        and a clock going backwards (a restarted simulation) restarts the schedule.
        """
        if self.next_index is None or now_ns + self.tolerance_ns < self.tick_ns(self.next_index - 1):
            # first call, or time went back: start at the tick at or before now
            self.next_index = max(0, int((now_ns + self.tolerance_ns) * self.rate_hz // 1e9))
        if now_ns + self.tolerance_ns < self.tick_ns(self.next_index):
            return None
        index = int((now_ns + self.tolerance_ns) * self.rate_hz // 1e9)
        while self.tick_ns(index + 1) <= now_ns + self.tolerance_ns:
            index += 1
        while index > 0 and self.tick_ns(index) > now_ns + self.tolerance_ns:
            index -= 1
        self.next_index = index + 1
        return self.tick_ns(index)
