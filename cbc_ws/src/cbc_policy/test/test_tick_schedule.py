import pytest

from cbc_policy.tick_schedule import TickSchedule


def sim_stamp_ns(k: int, dt_s: float = 1 / 30) -> int:
    return int(round(k * dt_s * 1e9))          # how cbc_sim stamps step k


def test_every_sim_step_is_one_tick_including_step_zero():
    s = TickSchedule(30.0)
    ticks = []
    for k in range(3000):
        now = sim_stamp_ns(k)
        ticks.append(s.due(now))
        assert s.due(now) is None                # polled again at the same time: nothing new
    assert ticks == [sim_stamp_ns(k) for k in range(3000)]


def test_fast_polling_between_steps_and_clock_jumps():
    s = TickSchedule(30.0)
    assert s.due(0) == 0
    assert s.due(10_000_000) is None             # 10 ms: before the next tick
    assert s.due(33_333_333) == 33_333_333
    assert s.due(200_000_000) == 200_000_000     # a jump over ticks reports the latest one only
    assert s.due(210_000_000) is None


def test_time_going_back_restarts_the_schedule():
    s = TickSchedule(30.0)
    for k in range(100):
        s.due(sim_stamp_ns(k))
    assert s.due(0) == 0
    assert s.due(sim_stamp_ns(1)) == sim_stamp_ns(1)


def test_other_rates_and_late_start():
    s = TickSchedule(10.0)
    assert s.due(1_234_000_000) == 1_200_000_000
    assert s.due(1_299_000_000) is None
    assert s.due(1_299_999_500) == 1_300_000_000   # within the 1 us tolerance of rounded stamps
    assert s.due(1_300_000_000) is None
    with pytest.raises(ValueError, match="rate_hz"):
        TickSchedule(0.0)
