"""The start gate: the run's start instant at launch or from one line later."""

from __future__ import annotations

import io

import pytest

from protocol.process.start_gate import FROM_STDIN, StartGate, start_instant


def test_the_argument_is_an_instant_or_stdin() -> None:
    assert start_instant("0") == 0
    assert start_instant("1797817039157578757") == 1797817039157578757
    assert start_instant(FROM_STDIN) == FROM_STDIN
    for bad in ("-1", "soon", "1.5", ""):
        with pytest.raises(ValueError):  # argparse: a usage error
            start_instant(bad)


def test_an_instant_known_at_launch_is_given_to_the_callback_at_once() -> None:
    gate = StartGate.from_argument(123)
    assert not gate.waiting
    assert gate.start_at_ns == 123
    seen: list[int] = []
    gate.on_start(seen.append)
    assert seen == [123]
    gate.give("456\n")  # nothing waits for a line any more
    assert gate.start_at_ns == 123
    assert seen == [123]


def test_no_instant_at_all_means_no_shared_start() -> None:
    gate = StartGate.from_argument(None)
    assert not gate.waiting
    assert gate.start_at_ns is None
    seen: list[int] = []
    gate.on_start(seen.append)
    assert seen == []
    assert gate.error is None


def test_the_instant_arrives_on_the_stream_and_is_called_back() -> None:
    gate = StartGate.from_argument(FROM_STDIN)
    assert gate.waiting
    assert gate.start_at_ns is None
    seen: list[int] = []
    gate.on_start(seen.append)
    assert seen == []
    gate.read_from(io.StringIO("1797817039157578757\nignored\n"))
    assert not gate.waiting
    assert gate.start_at_ns == 1797817039157578757
    assert seen == [1797817039157578757]
    assert gate.error is None


def test_an_instant_that_came_before_the_callback_is_given_when_it_is_set() -> None:
    gate = StartGate(waiting=True)
    gate.give(" 42 \n")
    seen: list[int] = []
    gate.on_start(seen.append)
    assert seen == [42]


@pytest.mark.parametrize(
    ("text", "error"),
    [
        ("", "ended before it arrived"),
        ("\n", "must be an integer"),
        ("soon\n", "must be an integer >= 0 [ns], got 'soon'"),
        ("-5\n", "got '-5'"),
    ],
)
def test_a_stream_without_an_instant_closes_the_gate_with_the_reason(
    text: str, error: str
) -> None:
    gate = StartGate(waiting=True)
    seen: list[int] = []
    gate.on_start(seen.append)
    gate.read_from(io.StringIO(text))
    assert not gate.waiting
    assert gate.start_at_ns is None
    assert gate.error is not None and error in gate.error
    assert seen == []


def test_a_broken_stream_closes_the_gate() -> None:
    stream = io.StringIO("123\n")
    stream.close()  # readline raises ValueError on a closed file
    gate = StartGate(waiting=True)
    gate.read_from(stream)
    assert not gate.waiting
    assert gate.error is not None and "ended" in gate.error


def test_a_known_instant_is_not_waited_for_even_if_asked() -> None:
    gate = StartGate(7, waiting=True)
    assert not gate.waiting
    assert gate.start_at_ns == 7
