"""Cost of the safety layer per cycle (``-m bench``; excluded by default).

Run: ``.venv/bin/python -m pytest tests/bench/test_safety_layer.py -m bench -s
-p no:cacheprovider``; ``make bench`` prints the same table. The cases are
described in :mod:`tests.bench.layer_cost`. Writes ``bench-results/safety.json``.
"""

from __future__ import annotations

import gc
import json
from pathlib import Path
from typing import Any

import pytest

from tests.bench.layer_cost import CASES, CYCLES, case_label, format_case, time_layer

OUT = Path(__file__).resolve().parents[2] / "bench-results" / "safety.json"


@pytest.mark.bench
def test_safety_layer_cost() -> None:
    gc.collect()
    out: dict[str, Any] = {}
    lines = [f"safety layer, UR5e, {CYCLES} cycles [µs] (filter | rows + filter):"]
    for pairs, speed, closed_loop in CASES:
        r = time_layer(pairs, speed, closed_loop=closed_loop)
        out[case_label(pairs, closed_loop)] = r
        lines.append(format_case(pairs, closed_loop, r))
        assert r["filter_p50_us"] < 1000.0  # a gross regression, not the budget
    print("\n" + "\n".join(lines))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"safety_layer": out}, indent=2) + "\n")
    print(f"wrote {OUT}")
