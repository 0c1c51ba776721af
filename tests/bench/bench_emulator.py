"""Benchmark of the emulator: output period with 1 and 4 clients, tick overruns,
input-to-applied latency and robot-side control latency. Prints a table and
writes JSON.

Run: ``make bench-emulator`` (or ``python tests/bench/bench_emulator.py
--duration 10 --out bench-results/emulator.json``). Clients run as separate
processes so that their measurements do not share a GIL with each other.
"""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing as mp
import platform
import socket
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from protocol.process.stats import summarize
from protocol.rtde import command_channel as cc
from robot_emulator.programs import load_swerve_program
from tests.support.processes import EmulatorProcess
from tests.support.rtde_client import RtdeTestClient

DT = 0.002
ECHO_REGISTER = "input_int_register_47"


def _stream_client(host: str, port: int, seconds: float, out: Any) -> None:
    """Receive outputs for ``seconds``; report arrival periods and gaps."""
    c = RtdeTestClient(host, port)
    c.handshake()
    c.setup_outputs(["timestamp", "actual_q", "actual_qd", "actual_TCP_pose"], 500.0)
    c.start()
    c.receive()
    arrivals: list[int] = []
    stamps: list[float] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sample = c.receive()
        arrivals.append(time.monotonic_ns())
        stamps.append(sample["timestamp"])
    c.close()
    periods = [b - a for a, b in itertools.pairwise(arrivals)]
    missing = sum(round((b - a) / DT) - 1 for a, b in itertools.pairwise(stamps))
    out.put(
        {
            "period_us": summarize(periods, 1e-3),
            "packages": len(stamps),
            "missing_ticks": missing,
        }
    )


def _input_latency(host: str, port: int, seconds: float) -> dict[str, Any]:
    """Write a register, time until an output package shows it."""
    c = RtdeTestClient(host, port)
    c.handshake()
    rid = c.setup_inputs([ECHO_REGISTER]).recipe_id
    c.setup_outputs(["timestamp", ECHO_REGISTER], 500.0)
    c.start()
    lat: list[int] = []
    value = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value += 1
        c.receive()
        t0 = time.monotonic_ns()
        c.send_inputs(rid, [value])
        while c.receive()[ECHO_REGISTER] != value:
            pass
        lat.append(time.monotonic_ns() - t0)
    c.close()
    return summarize(lat, 1e-3)


def _control_loop(emu: EmulatorProcess, seconds: float) -> None:
    """An echo controller over the swerve channel: one command per state."""
    c = RtdeTestClient(emu.host, emu.port())
    c.handshake()
    c.setup_outputs(["timestamp", "runtime_state", *cc.STATE_OUTPUTS], 500.0)
    rid = c.setup_inputs(cc.COMMAND_INPUTS).recipe_id
    c.start()
    with socket.create_connection((emu.host, emu.port("script"))) as s:
        s.sendall(load_swerve_program().encode())
    while c.receive()["runtime_state"] != 2:
        pass
    seq = 0
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        state = c.receive()
        seq += 1
        c.send_inputs(
            rid, [seq, state[cc.STATE_SEQ_REGISTER], 1, 0.05, 0, 0, 0, 0, 0, 1.0]
        )
    c.close()


def _phase(clients: int, seconds: float, extra: list[str]) -> dict[str, Any]:
    with EmulatorProcess(extra) as emu:
        queue: Any = mp.Queue()
        procs = [
            mp.Process(
                target=_stream_client, args=(emu.host, emu.port(), seconds, queue)
            )
            for _ in range(clients)
        ]
        for p in procs:
            p.start()
        results = [queue.get(timeout=seconds + 30) for _ in procs]
        for p in procs:
            p.join()
        emu.stop()
        summary = emu.summary()
    return {
        "clients": results,
        "tick_overruns": summary["tick_overruns"],
        "missed_ticks": summary["missed_ticks"],
        "tick_period_us": summary["tick_period_us"],
        "ticks": summary["ticks"],
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0, help="s per phase")
    parser.add_argument("--out", default="bench-results/emulator.json")
    parser.add_argument("--spin-us", type=int, default=300)
    args = parser.parse_args()
    extra = ["--set", f"spin_us={args.spin_us}"]
    seconds = args.duration
    result: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "cpus": mp.cpu_count()},
        "duration_s": seconds,
        "spin_us": args.spin_us,
    }
    print(f"emulator benchmark, {seconds:g} s per phase, spin {args.spin_us} µs")
    for n in (1, 4):
        print(f"  {n} streaming client(s) ...", flush=True)
        result[f"stream_{n}_clients"] = _phase(n, seconds, extra)
    print("  input-to-applied latency ...", flush=True)
    with EmulatorProcess(extra) as emu:
        result["input_to_output_us"] = _input_latency(emu.host, emu.port(), seconds)
        emu.stop()
    print("  control loop over the swerve channel ...", flush=True)
    with EmulatorProcess(extra) as emu:
        _control_loop(emu, seconds)
        emu.stop()
        s = emu.summary()
        result["control_loop"] = {
            k: s[k]
            for k in (
                "control_latency_us",
                "fresh_commands",
                "late_commands",
                "skipped_commands",
                "watchdog_trips",
                "tick_overruns",
                "tick_period_us",
            )
        }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")

    def f(d: dict[str, Any]) -> str:
        return f"p50 {d['p50']:8.1f}  p99 {d['p99']:8.1f}  max {d['max']:8.1f}"

    print("\nresults (µs)")
    for n in (1, 4):
        phase = result[f"stream_{n}_clients"]
        print(
            f"{n} client(s): emulator tick period {f(phase['tick_period_us'])}; "
            f"overruns {phase['tick_overruns']} of {phase['ticks']} ticks"
        )
        for i, c in enumerate(phase["clients"]):
            print(
                f"  client {i}: arrival period {f(c['period_us'])}; "
                f"{c['packages']} packages, {c['missing_ticks']} missing"
            )
    print(f"input -> visible in output: {f(result['input_to_output_us'])}")
    cl = result["control_loop"]
    print(
        f"control latency (robot side): {f(cl['control_latency_us'])}; "
        f"late {cl['late_commands']} of {cl['fresh_commands']}, "
        f"skipped {cl['skipped_commands']}, watchdog trips {cl['watchdog_trips']}"
    )
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
