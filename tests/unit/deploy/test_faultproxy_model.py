"""The fault proxy's pure model: distributions, order, loss, stalls (fixed seeds)."""

from __future__ import annotations

import itertools
import random
import statistics

import pytest

from deploy.faultproxy.model import (
    Decision,
    DirectionModel,
    FaultSettings,
    StallSchedule,
    Transport,
)

MS = 1_000_000
PERIOD = 2 * MS  # one unit every 2 ms, as the 500 Hz RTDE stream
N = 20_000


def _run(
    settings: FaultSettings, transport: Transport, *, seed: int = 7, n: int = N
) -> list[tuple[int, Decision]]:
    model = DirectionModel(settings, transport, random.Random(seed))
    return [(i * PERIOD, model.decide(i * PERIOD)) for i in range(n)]


def _delays_ms(rows: list[tuple[int, Decision]]) -> list[float]:
    return [(d.release_ns - t) / MS for t, d in rows if d.release_ns is not None]


def _releases(rows: list[tuple[int, Decision]]) -> list[int]:
    out = []
    for _, d in rows:
        assert d.release_ns is not None
        out.append(d.release_ns)
    return out


def _ordered(releases: list[int]) -> bool:
    return all(b >= a for a, b in itertools.pairwise(releases))


def test_no_faults_release_at_arrival() -> None:
    rows = _run(FaultSettings(), Transport.TCP, n=1000)
    assert all(d.release_ns == t for t, d in rows)
    assert not FaultSettings().active


def test_udp_delay_and_jitter_distribution() -> None:
    delays = _delays_ms(_run(FaultSettings(delay_ms=2.0, jitter_ms=1.0), Transport.UDP))
    assert len(delays) == N
    assert min(delays) >= 1.0 - 1e-6
    assert max(delays) <= 3.0 + 1e-6
    # Uniform on [1, 3] ms: mean 2, standard deviation 1/sqrt(3).
    assert statistics.fmean(delays) == pytest.approx(2.0, abs=0.02)
    assert statistics.pstdev(delays) == pytest.approx(1 / 3**0.5, rel=0.03)
    # Each third of the range holds a third of the samples.
    for lo in (1.0, 5 / 3, 7 / 3):
        share = sum(lo <= x < lo + 2 / 3 for x in delays) / N
        assert share == pytest.approx(1 / 3, abs=0.015)


def test_udp_jitter_reorders_and_tcp_never_does() -> None:
    settings = FaultSettings(delay_ms=2.0, jitter_ms=1.5)  # jitter > 1 period
    udp = _releases(_run(settings, Transport.UDP, n=5000))
    inversions = sum(b < a for a, b in itertools.pairwise(udp))
    assert inversions > 100
    assert not _ordered(udp)
    assert _ordered(_releases(_run(settings, Transport.TCP, n=5000)))
    delays = _delays_ms(_run(settings, Transport.TCP, n=5000))
    assert min(delays) >= 0.5 - 1e-6
    # Order costs delay: the mean is above the configured 2 ms, never below.
    assert 2.0 < statistics.fmean(delays) < 3.5


def test_jitter_larger_than_delay_clamps_at_zero() -> None:
    delays = _delays_ms(_run(FaultSettings(delay_ms=0.5, jitter_ms=1.0), Transport.UDP))
    assert min(delays) == 0.0
    assert sum(x == 0.0 for x in delays) / N == pytest.approx(0.25, abs=0.015)


@pytest.mark.parametrize("loss", [0.01, 0.1])
def test_udp_loss_rate(loss: float) -> None:
    rows = _run(FaultSettings(loss=loss), Transport.UDP)
    dropped = sum(d.dropped for _, d in rows)
    sigma = (N * loss * (1 - loss)) ** 0.5
    assert abs(dropped - N * loss) < 4 * sigma
    # Those not dropped leave at once (no delay configured).
    assert all(d.release_ns == t for t, d in rows if not d.dropped)


def test_tcp_loss_is_a_retransmission_hold_with_head_of_line_blocking() -> None:
    rows = _run(FaultSettings(loss=0.01, rto_ms=200.0), Transport.TCP)
    assert not any(d.dropped for _, d in rows)
    retransmitted = [(t, d) for t, d in rows if d.retransmitted]
    sigma = (N * 0.01 * 0.99) ** 0.5
    assert abs(len(retransmitted) - N * 0.01) < 4 * sigma
    for t, d in retransmitted:
        assert d.release_ns is not None
        assert d.release_ns >= t + 200 * MS
    # The chunk after a retransmitted one waits behind it.
    index = next(i for i, (_, d) in enumerate(rows) if d.retransmitted)
    assert rows[index + 1][1].release_ns == rows[index][1].release_ns
    assert _ordered(_releases(rows))


def test_lossless_first_spares_the_setup() -> None:
    rows = _run(FaultSettings(loss=0.5, lossless_first=100), Transport.UDP, n=1000)
    assert not any(d.dropped for _, d in rows[:100])
    assert 400 < sum(d.dropped for _, d in rows[100:]) < 500


def test_periodic_stalls_hold_everything_to_the_window_end() -> None:
    settings = FaultSettings(stall_every_s=2.0, stall_ms=50.0)
    for transport in Transport:
        rows = _run(settings, transport, n=5000)  # 10 s
        schedule = StallSchedule(settings)
        assert schedule.started(10_000 * MS - 1) == 4  # at 2, 4, 6, 8 s
        windows = [(k * 2000 * MS, k * 2000 * MS + 50 * MS) for k in range(1, 5)]
        for t, d in rows:
            assert d.release_ns is not None
            inside = next(((s, e) for s, e in windows if s <= t < e), None)
            if inside is None:
                assert d.release_ns == t and not d.stalled
            else:
                assert d.release_ns == inside[1] and d.stalled
            assert not any(s <= d.release_ns < e for s, e in windows)
        assert sum(d.stalled for _, d in rows) == 4 * 25  # 50 ms / 2 ms each


def test_one_off_stall_and_delay_combined() -> None:
    settings = FaultSettings(delay_ms=1.0, stall_ms=300.0, stall_at_s=(5.0,))
    rows = _run(settings, Transport.TCP, n=5000)
    held = [(t, d) for t, d in rows if d.stalled]
    # Due (arrival + 1 ms) inside [5.0, 5.3) s: the arrivals 5.000..5.298 s.
    assert len(held) == 150
    assert {d.release_ns for _, d in held} == {5300 * MS}
    assert StallSchedule(settings).started(5000 * MS) == 1
    assert StallSchedule(settings).started(4999 * MS) == 0


def test_chained_windows_release_after_the_last() -> None:
    schedule = StallSchedule(FaultSettings(stall_ms=100.0, stall_at_s=(1.0, 1.05, 1.1)))
    assert schedule.hold_until(1000 * MS) == 1200 * MS
    assert schedule.hold_until(999 * MS) == 999 * MS
    assert schedule.hold_until(1200 * MS) == 1200 * MS


def test_directions_are_independent_and_seeds_reproducible() -> None:
    settings = FaultSettings(delay_ms=2.0, jitter_ms=1.0, loss=0.1)
    a = _run(settings, Transport.UDP, seed=1, n=500)
    b = _run(settings, Transport.UDP, seed=1, n=500)
    c = _run(settings, Transport.UDP, seed=2, n=500)
    assert a == b
    assert a != c


@pytest.mark.parametrize(
    "kwargs",
    [
        {"delay_ms": -1.0},
        {"jitter_ms": float("nan")},
        {"loss": 1.5},
        {"stall_ms": 3000.0, "stall_every_s": 2.0},
        {"stall_at_s": (-1.0,)},
        {"lossless_first": -1},
    ],
)
def test_invalid_settings_are_refused(kwargs: dict[str, object]) -> None:
    with pytest.raises(ValueError):
        FaultSettings(**kwargs)  # type: ignore[arg-type]


def test_settings_describe_themselves_in_one_line() -> None:
    text = FaultSettings(
        delay_ms=2, jitter_ms=1, loss=0.01, stall_ms=50, stall_every_s=2
    ).describe()
    assert text == "delay 2+-1 ms, loss 1 %, stall 50 ms every 2 s"
    assert FaultSettings().describe() == "none"
