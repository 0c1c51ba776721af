"""Benchmark of the fault proxy's own latency with every fault off (or some on).

Pings a loopback echo server at 500 Hz with 100 B, directly and through
``python -m deploy.faultproxy``, interleaved in blocks so both see the same
machine, and prints the round trips' p50/p99 and the proxy's own counts as JSON.

Run: ``python tests/bench/bench_faultproxy.py [--transport udp] [--pings 2500]
[--out bench-results/faultproxy.json] [-- PROXY FLAGS...]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from deploy.rundir import read_json
from protocol.process.stats import percentiles
from tests.support.faultproxy import EchoServer, ping, start_proxy


def measure_overhead(
    transport: str = "tcp",
    *,
    count: int = 2500,
    rate_hz: float = 500.0,
    block: int = 250,
    proxy_args: Sequence[str] = (),
) -> dict[str, Any]:
    """The proxy's added round trip with the given flags (default: no faults).

    Pings an echo server at ``rate_hz`` directly and through the proxy in
    alternating blocks of ``block`` (so both see the same machine), and
    returns p50/p99 of each [µs] and of the difference of the medians.
    A round trip crosses the proxy twice (once each way).
    """
    echo = EchoServer(transport)
    direct: list[float] = []
    proxied: list[float] = []
    fd, name = tempfile.mkstemp(prefix="faultproxy-", suffix=".json")
    os.close(fd)
    summary_path = Path(name)
    args = (*proxy_args, "--summary", str(summary_path))
    try:
        with start_proxy(echo.address, transport, args) as (_proc, address):
            done = 0
            while done < count:
                n = min(block, count - done)
                direct += ping(echo.address, transport, n, rate_hz)
                proxied += ping(address, transport, n, rate_hz)
                done += n
    finally:
        echo.close()
    own = read_json(summary_path).get("directions", {})
    summary_path.unlink(missing_ok=True)

    def stats(x: list[float]) -> dict[str, float]:
        answered = [v for v in x if math.isfinite(v)]
        p50, p99 = percentiles(answered, (50, 99))
        return {"p50": round(p50, 1), "p99": round(p99, 1), "n": len(answered)}

    d, p = stats(direct), stats(proxied)
    return {
        "transport": transport,
        "pings": count,
        "rate_hz": rate_hz,
        "proxy_args": list(proxy_args),
        "direct_rtt_us": d,
        "proxied_rtt_us": p,
        "added_rtt_p50_us": round(p["p50"] - d["p50"], 1),
        "added_rtt_p99_us": round(p["p99"] - d["p99"], 1),
        "proxy_added_us": {k: v.get("added_delay_us") for k, v in own.items()},
        "proxy_release_error_us": {
            k: v.get("release_error_us") for k, v in own.items()
        },
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--transport", choices=["tcp", "udp"], default="tcp")
    parser.add_argument("--pings", type=int, default=2500)
    parser.add_argument("--out", default="bench-results/faultproxy.json")
    parser.add_argument("proxy_args", nargs="*", help="flags for the proxy")
    args = parser.parse_args()
    result = measure_overhead(
        args.transport, count=args.pings, proxy_args=args.proxy_args
    )
    text = json.dumps(result, indent=2)
    print(text)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
