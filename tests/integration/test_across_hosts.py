"""The PC/robot split across three network namespaces: case 2 end to end.

The emulator (the robot), the feed and the PC (the zenoh router and the
controller) each get a network namespace of their own, joined by a bridge in a
fourth; their addresses exist only inside those namespaces, so nothing leaves
the machine, and every namespace is removed afterwards whatever happens. Zenoh
runs through the router, the feed and the controller as its clients
(``deploy/zenoh/``), as a deployment across machines would. Skipped, with the
reason, where network namespaces cannot be created (not root, no ``ip``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.cell import CASE2, Process
from tests.support.processes import REPO

SUFFIX = f"{os.getpid() % 10000}"
SUBNET = f"10.213.{os.getpid() % 250}"
HOSTS = {"robot": f"{SUBNET}.1", "feed": f"{SUBNET}.2", "pc": f"{SUBNET}.3"}
SWITCH = f"swsw{SUFFIX}"


def _ns(name: str) -> str:
    return f"sw{name}{SUFFIX}"


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def namespaces() -> Iterator[dict[str, str]]:
    """Three namespaces on one bridge; always removed."""
    if shutil.which("ip") is None:
        pytest.skip("no `ip` command (iproute2) to create network namespaces")
    try:
        _ip("netns", "add", SWITCH)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create network namespaces here: {exc.stderr.strip()}")
    created = [SWITCH]
    try:
        _ip("-n", SWITCH, "link", "add", "br0", "type", "bridge")
        _ip("-n", SWITCH, "link", "set", "br0", "up")
        for name, address in HOSTS.items():
            ns = _ns(name)
            _ip("netns", "add", ns)
            created.append(ns)
            port = f"p{name}"
            # The pair is born inside the namespaces: nothing in the root one.
            _ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name",
                port, "netns", SWITCH)  # fmt: skip
            _ip("-n", SWITCH, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{address}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
        yield {name: _ns(name) for name in HOSTS}
    finally:
        for ns in reversed(created):
            subprocess.run(["ip", "netns", "del", ns], check=False, capture_output=True)


def _in(ns: str, args: list[str], log: Path) -> Process:
    """``python ARGS`` inside the network namespace ``ns``."""
    return Process(args, log, prefix=("ip", "netns", "exec", ns))


def test_case2_across_three_hosts_through_a_router(
    namespaces: dict[str, str], tmp_path: Path
) -> None:
    robot, feed_ip, pc = HOSTS["robot"], HOSTS["feed"], HOSTS["pc"]
    router_endpoint = f"tcp/{pc}:7447"
    client = str(REPO / "deploy" / "zenoh" / "client.json5")
    emulator_summary = tmp_path / "emulator.json"
    processes: list[Process] = []
    try:
        emulator = _in(
            namespaces["robot"],
            [
                *("-m", "robot_emulator", "--host", robot, "--allow-remote"),
                *CASE2,
                *("--summary", str(emulator_summary)),
            ],
            tmp_path / "emulator.log",
        )
        processes.append(emulator)
        router = _in(
            namespaces["pc"],
            ["-m", "deploy.router", "--listen", router_endpoint, "--allow-remote"],
            tmp_path / "router.log",
        )
        processes.append(router)
        emulator.wait_for("ready: listening on")
        router.wait_for("ready: zenoh router listening on")
        feed = _in(
            namespaces["feed"],
            [
                *("-m", "obstacle_feed", "--scenario", "case2", "--duration", "0"),
                *("--zenoh-config", client, "--connect", router_endpoint),
            ],
            tmp_path / "feed.log",
        )
        processes.append(feed)
        feed.wait_for("ready: publishing")
        controller = _in(
            namespaces["pc"],
            [
                *("-m", "controller", "--robot-host", robot, "--scenario", "case2"),
                *("--zenoh-config", client, "--feed-connect", router_endpoint),
                *("--out", str(tmp_path)),
            ],
            tmp_path / "controller.log",
        )
        processes.append(controller)
        assert controller.wait(60.0) == 0, controller.text()
    finally:
        for p in reversed(processes):
            p.stop()
    s = json.loads((tmp_path / "controller_summary.json").read_text())
    truth = json.loads(emulator_summary.read_text())
    print(  # noqa: T201
        f"\nacross hosts: goal error {s['final_position_error_m'] * 1e3:.1f} mm, "
        f"min clearance {truth['min_clearance_m'] * 1e3:.1f} mm, "
        f"{s['scenes_received']} scenes, feed clock offset "
        f"{s['feed_clock_offset_ms']} ms, {feed_ip} -> {pc} -> {robot}"
    )
    assert s["goal_reached"], s["final_position_error_m"]
    assert s["scenes_received"] > 100
    assert s["stale_episodes"] <= 1  # only until the first scene, if at all
    assert truth["contacts"] == 0 and truth["min_clearance_m"] > 0.05
