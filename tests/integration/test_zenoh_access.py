"""Zenoh with mutual TLS and access control: who may publish obstacles.

Real sessions on loopback only: the real feed (``python -m obstacle_feed``)
with the config ``python -m deploy.zenoh_secure`` generated, the controller's
subscriber (:class:`controller.obstacle_subscriber.ObstacleSubscriber`, opened
with :func:`controller.obstacle_subscriber.zenoh_config`) and intruders with
a certificate from the same CA (CN ``intruder``), from another CA, none at
all, or plain tcp. Every refusal is paired with a control run in which the
same intruder, the ACL turned off, *is* heard, so the assertions can fail.

Intruders publish valid scenes (:func:`protocol.wire.obstacles.encode_scene`) with
source :data:`INTRUDER`: the controller's decoder would accept them.

Intruders that attack through the feed run in client mode: the feed (a peer)
routes for its clients, so without ACL their puts reach the controller. An
intruder in peer mode is not relayed by one peer to another (zenoh 1.10,
checked while writing these tests), so it shows nothing either way.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh

from controller.obstacle_subscriber import ObstacleSubscriber, zenoh_config
from deploy.zenoh_secure import (
    CONTROLLER_CN,
    FEED_CN,
    Identity,
    controller_settings,
    feed_settings,
    write_json5,
)
from protocol.wire.feed_description import decode_description
from protocol.wire.keys import describe_key, feed_liveliness_key, scene_key
from protocol.wire.obstacles import (
    Obstacle,
    ObstacleSchemaError,
    Scene,
    Shape,
    decode_scene,
    encode_scene,
)
from tests.support.processes import free_port

pytestmark = pytest.mark.timeout(40)

REPO = Path(__file__).resolve().parents[2]
SCENARIO = "case2"
INTRUDER = "INTRUDER-was-here"
INTRUDER_CN = "intruder"
READY = re.compile(r"ready: publishing \S+ on \S+ at [\d.]+ Hz, listening on (.*)$")
PUBLISH_S = 1.0
"""How long an intruder publishes (at 100 Hz): about 100 chances to get through,
after its declarations have had 0.5 s to propagate."""


# ---------------------------------------------------- helpers


@dataclass(frozen=True)
class Pki:
    """What one run of ``python -m deploy.zenoh_secure`` wrote."""

    dir: Path
    port: int

    @property
    def ca(self) -> Path:
        return self.dir / "ca.pem"

    def identity(self, cn: str) -> Identity:
        return Identity(cn, self.dir / f"{cn}.pem", self.dir / f"{cn}.key")

    @property
    def endpoint(self) -> str:
        return f"tls/127.0.0.1:{self.port}"


def _generate(out: Path, *extra: str) -> Pki:
    port = free_port()
    done = subprocess.run(
        [sys.executable, "-m", "deploy.zenoh_secure", str(out), "--port", str(port)]
        + [arg for cn in extra for arg in ("--extra-cn", cn)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert done.returncode == 0, done.stderr
    return Pki(out, port)


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """A CA with the feed's, the controller's and an intruder's certificates."""
    return _generate(tmp_path_factory.mktemp("pki"), INTRUDER_CN)


@pytest.fixture(scope="module")
def other_pki(tmp_path_factory: pytest.TempPathFactory) -> Pki:
    """Another CA issuing the same CNs: its certificates must not be trusted."""
    return _generate(tmp_path_factory.mktemp("other-pki"))


class Feed:
    """``python -m obstacle_feed`` as a subprocess, ready when constructed."""

    def __init__(self, args: Sequence[str]) -> None:
        self.lines: list[str] = []
        self.listening: str | None = None
        self._ready = threading.Event()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "obstacle_feed", *args],
            cwd=REPO,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        if not self._ready.wait(20.0):
            self.kill()
            raise AssertionError("feed not ready:\n" + self.log())

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip("\n"))
            match = READY.search(line)
            if match:
                self.listening = match[1]
                self._ready.set()

    def log(self) -> str:
        return "\n".join(self.lines)

    def terminate(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(10.0)
        self._reader.join(2.0)
        return code

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5.0)


@pytest.fixture
def feeds() -> Iterator[list[Feed]]:
    """Feeds a test started; killed at the end whatever happened."""
    started: list[Feed] = []
    yield started
    for feed in started:
        feed.kill()


@pytest.fixture
def sessions() -> Iterator[list[zenoh.Session]]:
    """Sessions a test opened; closed at the end."""
    opened: list[zenoh.Session] = []
    yield opened
    for session in reversed(opened):
        session.close()  # type: ignore[no-untyped-call]


def start_feed(feeds: list[Feed], config: Path, *listen: str) -> Feed:
    """The real feed with ``config``; ``listen`` overrides its endpoint."""
    args = ["--zenoh-config", str(config), "--scenario", SCENARIO, "--duration", "0"]
    feed = Feed([*args, *(a for ep in listen for a in ("--listen", ep))])
    feeds.append(feed)
    return feed


def write_config(path: Path, settings: dict[str, Any]) -> Path:
    write_json5(path, settings, "test variant")
    return path


def feed_config(pki: Pki, tmp_path: Path, *, acl: bool) -> Path:
    """The generator's feed settings, ACL on or off (endpoint: --listen)."""
    settings = feed_settings(pki.ca, pki.identity(FEED_CN), [pki.endpoint], acl=acl)
    return write_config(tmp_path / f"feed-acl-{acl}.json5", settings)


def controller_config(
    pki: Pki, tmp_path: Path, *, acl: bool, listen: Sequence[str] = ()
) -> Path:
    """The generator's controller settings, ACL on or off, maybe listening."""
    settings = controller_settings(
        pki.ca, pki.identity(CONTROLLER_CN), [pki.endpoint], acl=acl
    )
    settings["listen"]["endpoints"] = list(listen)
    return write_config(tmp_path / f"controller-acl-{acl}.json5", settings)


def open_controller(
    sessions: list[zenoh.Session], file: Path, connect: Sequence[str] = ()
) -> zenoh.Session:
    """The controller's session, built as the controller builds it."""
    session = zenoh.open(zenoh_config(connect, str(file)))
    sessions.append(session)
    return session


def intruder_config(
    pki: Pki | None,
    cn: str | None,
    *,
    mode: str,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
) -> zenoh.Config:
    """An attacker's session: TLS trusting ``pki``'s CA, ``cn``'s certificate
    (None: no client certificate), or plain tcp endpoints (``pki`` None)."""
    settings: dict[str, Any] = {
        "mode": mode,
        "scouting/multicast/enabled": False,
        "connect/endpoints": list(connect),
        "listen/endpoints": list(listen),
        "connect/retry": {"period_init_ms": 100, "period_max_ms": 500},
    }
    if pki is not None:
        tls = "transport/link/tls"
        settings[f"{tls}/root_ca_certificate"] = str(pki.ca)
        if cn is not None:
            ident = pki.identity(cn)
            for side in ("listen", "connect"):
                settings[f"{tls}/{side}_certificate"] = str(ident.certificate)
                settings[f"{tls}/{side}_private_key"] = str(ident.private_key)
            settings[f"{tls}/enable_mtls"] = True
    config = zenoh.Config()
    for key, value in settings.items():
        config.insert_json5(key, json.dumps(value))
    return config


class Heard:
    """Every scene a subscriber callback sees, counted by ``source``."""

    def __init__(self) -> None:
        self.sources: Counter[str] = Counter()

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            self.sources[decode_scene(sample.payload.to_bytes()).source] += 1
        except ObstacleSchemaError:
            self.sources["<invalid>"] += 1


def listen_to(session: zenoh.Session) -> tuple[Heard, zenoh.Subscriber[None]]:
    heard = Heard()
    return heard, session.declare_subscriber(scene_key(), heard)


def intruder_scene(seq: int) -> bytes:
    """A scene the controller's decoder accepts: a big sphere in the path."""
    sphere = Obstacle(0, Shape.SPHERE, (0.45, 0.0, 0.35), size=(0.25,))
    return encode_scene(Scene(seq, time.time_ns(), 0.0, (sphere,), source=INTRUDER))


def publish_as_intruder(session: zenoh.Session, duration_s: float = PUBLISH_S) -> int:
    """Publish intruder scenes at 100 Hz for ``duration_s``; returns how many."""
    publisher = session.declare_publisher(scene_key())
    deadline = time.monotonic() + duration_s
    sent = 0
    while time.monotonic() < deadline:
        publisher.put(intruder_scene(sent))
        sent += 1
        time.sleep(0.01)
    time.sleep(0.3)  # the last ones in flight
    publisher.undeclare()  # type: ignore[no-untyped-call]
    return sent


def wait_until(predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.01)


def listening_ports() -> set[tuple[str, int]]:
    """(protocol, port) of the sockets this process listens on or has bound
    for UDP, from /proc (Linux)."""
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue  # closed meanwhile
        if target.startswith("socket:["):
            inodes.add(target[len("socket:[") : -1])
    found = set()
    for table in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/self/net/{table}", encoding="ascii") as fh:
            rows = [line.split() for line in fh.readlines()[1:]]
        for row in rows:
            local, state, inode = row[1], row[3], row[9]
            if inode in inodes and (table.startswith("udp") or state == "0A"):
                found.add((table.rstrip("6"), int(local.rsplit(":", 1)[1], 16)))
    return found


# ---------------------------------------------------- (a) the feed is heard
def test_generated_configs_carry_the_feeds_scenes(
    pki: Pki, feeds: list[Feed], sessions: list[zenoh.Session]
) -> None:
    """The generated files as they are: endpoints, certificates and ACL."""
    feed = start_feed(feeds, pki.dir / "feed.json5")
    assert feed.listening == pki.endpoint
    session = open_controller(sessions, pki.dir / "controller.json5")
    subscriber = ObstacleSubscriber(session)
    sources = set()

    def fifty_scenes() -> bool:
        scene = subscriber.poll()
        if scene is not None:
            sources.add(scene.source)
        return subscriber.received >= 50

    wait_until(fifty_scenes)
    assert sources == {SCENARIO}
    assert subscriber.rejected == 0
    # The feed's other services pass the ACL too: describe and liveliness.
    replies = list(session.get(describe_key(), timeout=5.0))
    assert len(replies) == 1
    assert replies[0].ok is not None, replies[0].err
    assert decode_description(replies[0].ok.payload.to_bytes()).scenario == SCENARIO
    tokens = list(session.liveliness().get(feed_liveliness_key(), timeout=5.0))
    assert [str(t.ok.key_expr) for t in tokens if t.ok] == [feed_liveliness_key()]
    subscriber.close()
    assert feed.terminate() == 0, feed.log()


# ---------------------------------------------------- (b) intruder at the feed
@dataclass
class Intrusion:
    """What happened while an intruder published through the feed."""

    at_controller: Counter[str]
    feed_scenes_during: int
    intruder_heard: Counter[str]
    sent: int


def intrude_through_the_feed(
    pki: Pki,
    tmp_path: Path,
    feeds: list[Feed],
    sessions: list[zenoh.Session],
    *,
    feed_acl: bool,
    controller_acl: bool,
) -> Intrusion:
    port = free_port()
    endpoint = f"tls/127.0.0.1:{port}"
    feed = start_feed(feeds, feed_config(pki, tmp_path, acl=feed_acl), endpoint)
    controller = open_controller(
        sessions, controller_config(pki, tmp_path, acl=controller_acl), [endpoint]
    )
    heard, _ = listen_to(controller)
    wait_until(lambda: heard.sources[SCENARIO] >= 10)
    intruder = zenoh.open(
        intruder_config(pki, INTRUDER_CN, mode="client", connect=[endpoint])
    )
    sessions.append(intruder)
    intruder_heard, _ = listen_to(intruder)
    time.sleep(0.5)  # declarations propagate
    before = heard.sources[SCENARIO]
    sent = publish_as_intruder(intruder)
    during = heard.sources[SCENARIO] - before
    assert feed.proc.poll() is None, feed.log()
    return Intrusion(Counter(heard.sources), during, intruder_heard.sources, sent)


def test_control_without_acl_the_intruder_is_heard(
    pki: Pki, tmp_path: Path, feeds: list[Feed], sessions: list[zenoh.Session]
) -> None:
    """The control run: the same intruder, ACL off at both ends."""
    result = intrude_through_the_feed(
        pki, tmp_path, feeds, sessions, feed_acl=False, controller_acl=False
    )
    assert result.at_controller[INTRUDER] >= result.sent // 2, result
    assert result.intruder_heard[SCENARIO] > 0, result


def test_acl_refuses_an_intruder_certificate_from_the_same_ca(
    pki: Pki, tmp_path: Path, feeds: list[Feed], sessions: list[zenoh.Session]
) -> None:
    """(b) CN intruder links (its TLS is valid) but may neither put nor read."""
    result = intrude_through_the_feed(
        pki, tmp_path, feeds, sessions, feed_acl=True, controller_acl=True
    )
    assert result.sent >= 50
    assert result.at_controller[INTRUDER] == 0, result
    assert result.at_controller["<invalid>"] == 0, result
    # The feed's scenes kept arriving meanwhile (100 Hz for >= 1.3 s).
    assert result.feed_scenes_during >= 85, result
    # It hears its own puts (same session), never the feed's.
    assert result.intruder_heard[SCENARIO] == 0, result


def test_controller_acl_alone_does_not_stop_puts_relayed_by_the_feed(
    pki: Pki, tmp_path: Path, feeds: list[Feed], sessions: list[zenoh.Session]
) -> None:
    """A limit, pinned: the ACL judges the link's peer, not the publisher.

    The feed relays the intruder's puts as its own link's traffic (CN
    obstacle-feed), so the controller's "feed only" rule lets them in: the
    feed's own ACL is what refuses them.
    """
    result = intrude_through_the_feed(
        pki, tmp_path, feeds, sessions, feed_acl=False, controller_acl=True
    )
    assert result.at_controller[INTRUDER] > 0, result


# ---------------------------------------------------- (b, d) no valid certificate
@pytest.mark.parametrize("client", ["no-certificate", "other-ca", "plain-tcp"])
def test_feed_refuses_clients_without_a_valid_certificate(
    pki: Pki,
    other_pki: Pki,
    tmp_path: Path,
    *,
    feeds: list[Feed],
    sessions: list[zenoh.Session],
    client: str,
) -> None:
    port = free_port()
    start_feed(feeds, feed_config(pki, tmp_path, acl=True), f"tls/127.0.0.1:{port}")
    tls = [f"tls/127.0.0.1:{port}"]
    # Control: a certificate of this CA links (even one the ACL gives nothing).
    sessions.append(
        zenoh.open(intruder_config(pki, INTRUDER_CN, mode="client", connect=tls))
    )
    config = {
        "no-certificate": lambda: intruder_config(
            pki, None, mode="client", connect=tls
        ),
        # Same CN as the controller, trusted CA set to its own: no.
        "other-ca": lambda: intruder_config(
            other_pki, CONTROLLER_CN, mode="client", connect=tls
        ),
        "plain-tcp": lambda: intruder_config(
            None, None, mode="client", connect=[f"tcp/127.0.0.1:{port}"]
        ),
    }[client]()
    began = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        sessions.append(zenoh.open(config))
    assert time.monotonic() - began < 15.0


def test_plain_tcp_peer_hears_nothing_from_the_tls_endpoint(
    pki: Pki, tmp_path: Path, feeds: list[Feed], sessions: list[zenoh.Session]
) -> None:
    """(d) A peer keeps retrying rather than failing: it never gets a scene."""
    port = free_port()
    start_feed(feeds, feed_config(pki, tmp_path, acl=False), f"tls/127.0.0.1:{port}")
    plain = zenoh.open(
        intruder_config(None, None, mode="peer", connect=[f"tcp/127.0.0.1:{port}"])
    )
    sessions.append(plain)
    plain_heard, _ = listen_to(plain)
    # Control, ACL off: a TLS peer with a certificate of the CA hears scenes.
    tls = zenoh.open(
        intruder_config(
            pki, INTRUDER_CN, mode="peer", connect=[f"tls/127.0.0.1:{port}"]
        )
    )
    sessions.append(tls)
    tls_heard, _ = listen_to(tls)
    wait_until(lambda: tls_heard.sources[SCENARIO] >= 100)
    assert plain_heard.sources.total() == 0
    assert list(plain.info.peers_zid()) == []


# ---------------------------------------------------- (c) straight to the controller
@pytest.mark.skipif(not Path("/proc/self/net/tcp").exists(), reason="needs /proc")
def test_generated_controller_listens_nowhere(
    pki: Pki, sessions: list[zenoh.Session]
) -> None:
    """(c) No socket to connect to: nothing can reach the controller first."""
    file = pki.dir / "controller.json5"
    loaded = zenoh.Config.from_file(file)
    assert json.loads(loaded.get_json("listen/endpoints")) == []
    assert json.loads(loaded.get_json("scouting/multicast/enabled")) is False
    before = listening_ports()
    open_controller(sessions, file)
    time.sleep(0.5)
    assert listening_ports() - before == set()
    # Control: the detector sees a listener when there is one.
    port = free_port()
    feed = zenoh.Config.from_file(pki.dir / "feed.json5")
    feed.insert_json5("listen/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    sessions.append(zenoh.open(feed))
    assert ("tcp", port) in listening_ports() - before


@pytest.mark.parametrize("acl", [False, True], ids=["control-acl-off", "acl-on"])
def test_controller_given_a_listener_refuses_a_direct_intruder(
    pki: Pki, tmp_path: Path, sessions: list[zenoh.Session], acl: bool
) -> None:
    """(c) If a deployment adds a listener, the controller's ACL still holds."""
    endpoint = f"tls/127.0.0.1:{free_port()}"
    controller = open_controller(
        sessions, controller_config(pki, tmp_path, acl=acl, listen=[endpoint])
    )
    heard, _ = listen_to(controller)
    intruder = zenoh.open(
        intruder_config(pki, INTRUDER_CN, mode="peer", connect=[endpoint])
    )
    sessions.append(intruder)
    wait_until(lambda: len(list(controller.info.peers_zid())) == 1)
    time.sleep(0.5)
    sent = publish_as_intruder(intruder)
    if acl:
        assert heard.sources.total() == 0, heard.sources
    else:
        assert heard.sources[INTRUDER] >= sent // 2, heard.sources


# ---------------------------------------------------- an impostor feed
@pytest.mark.parametrize("acl", [False, True], ids=["control-acl-off", "acl-on"])
@pytest.mark.parametrize("link", ["tcp", "tls"])
def test_controller_refuses_an_impostor_feed(
    pki: Pki, tmp_path: Path, sessions: list[zenoh.Session], link: str, acl: bool
) -> None:
    """Defence in depth: a wrong --feed-connect leads to someone else.

    The impostor listens on plain tcp (the controller's TLS settings do not
    stop a tcp/ endpoint) or on TLS with the intruder's certificate, which
    passes the TLS checks (same CA, SAN 127.0.0.1) but has the wrong CN.
    """
    endpoint = f"{link}/127.0.0.1:{free_port()}"
    impostor = zenoh.open(
        intruder_config(
            pki if link == "tls" else None,
            INTRUDER_CN,
            mode="peer",
            listen=[endpoint],
        )
    )
    sessions.append(impostor)
    controller = open_controller(
        sessions, controller_config(pki, tmp_path, acl=acl), [endpoint]
    )
    heard, _ = listen_to(controller)
    wait_until(lambda: len(list(controller.info.peers_zid())) == 1)
    time.sleep(0.5)
    sent = publish_as_intruder(impostor)
    if acl:
        assert heard.sources.total() == 0, heard.sources
    else:
        assert heard.sources[INTRUDER] >= sent // 2, heard.sources
