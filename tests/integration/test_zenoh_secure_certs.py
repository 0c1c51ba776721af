"""The secure zenoh generator's output: certificates made with openssl, configs.

The configs' effect on real sessions is in tests/integration/test_zenoh_access.py.
"""

from __future__ import annotations

import json
import shutil
import stat
import subprocess
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy import zenoh_secure
from deploy.zenoh_secure import (
    CONTROLLER_CN,
    FEED_CN,
    Generated,
    SecureConfigError,
    generate,
)
from protocol.process.zenoh_settings import PEER_SETTINGS

pytestmark = [
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl"),
    pytest.mark.timeout(120),
]


def value(zconfig: zenoh.Config, key: str) -> Any:
    raw = zconfig.get_json(key)
    return json.loads(raw) if isinstance(raw, str) else raw


def openssl(*args: str) -> str:
    done = subprocess.run(
        ["openssl", *args], capture_output=True, text=True, check=False, timeout=30
    )
    return done.stdout + done.stderr


@pytest.fixture(scope="module")
def generated(tmp_path_factory: pytest.TempPathFactory) -> Generated:
    return generate(
        tmp_path_factory.mktemp("secure"),
        port=7555,
        readers=["robot-emulator"],
        extra_cns=["intruder"],
    )


def test_writes_the_files_with_private_keys_private(generated: Generated) -> None:
    names = {p.name for p in generated.out_dir.iterdir()}
    assert names == {
        "ca.pem",
        "feed.json5",
        "controller.json5",
        "robot-emulator.json5",
        *(
            f"{cn}.{ext}"
            for cn in (FEED_CN, CONTROLLER_CN, "robot-emulator", "intruder")
            for ext in ("pem", "key")
        ),
    }
    for identity in generated.identities.values():
        assert stat.S_IMODE(identity.private_key.stat().st_mode) == 0o600
        assert "PRIVATE KEY" in identity.private_key.read_text()
    assert "ca.key" not in names  # deleted once it signed


def test_certificates_chain_to_the_ca_with_cn_and_san(generated: Generated) -> None:
    for cn, identity in generated.identities.items():
        cert = str(identity.certificate)
        assert f"{cert}: OK" in openssl(
            "verify", "-CAfile", str(generated.ca_certificate), cert
        )
        text = openssl(
            "x509", "-in", cert, "-noout", "-subject", "-ext", "subjectAltName"
        )
        assert f"CN = {cn}" in text or f"CN={cn}" in text
        assert "IP Address:127.0.0.1" in text
        assert f"DNS:{cn}" in text


def test_each_run_makes_its_own_ca(generated: Generated, tmp_path: Path) -> None:
    other = generate(tmp_path / "other")
    cert = str(other.identities[FEED_CN].certificate)
    assert "OK" not in openssl("verify", "-CAfile", str(generated.ca_certificate), cert)


def test_configs_load_in_zenoh(generated: Generated) -> None:
    feed = zenoh.Config.from_file(generated.feed_config)
    controller = zenoh.Config.from_file(generated.controller_config)
    assert generated.endpoint == "tls/127.0.0.1:7555"
    assert value(feed, "listen/endpoints") == [generated.endpoint]
    assert value(feed, "connect/endpoints") == []
    assert value(controller, "listen/endpoints") == []
    assert value(controller, "connect/endpoints") == [generated.endpoint]
    for zconfig in (feed, controller):
        for key, setting in PEER_SETTINGS.items():
            assert value(zconfig, key) == setting, key
        assert value(zconfig, "scouting/gossip/enabled") is False
        assert value(zconfig, "transport/link/tls/enable_mtls") is True
        assert value(zconfig, "transport/link/tls/verify_name_on_connect") is True
        ca = Path(value(zconfig, "transport/link/tls/root_ca_certificate"))
        assert ca == generated.ca_certificate
        assert ca.is_absolute()
        assert value(zconfig, "access_control/enabled") is True
        assert value(zconfig, "access_control/default_permission") == "deny"
    feed_cns = value(feed, "access_control/subjects")[0]["cert_common_names"]
    assert feed_cns == sorted([CONTROLLER_CN, "robot-emulator"])
    controller_cns = value(controller, "access_control/subjects")[0][
        "cert_common_names"
    ]
    assert controller_cns == [FEED_CN]
    reader = zenoh.Config.from_file(generated.configs["robot-emulator"])
    reader_key = Path(value(reader, "transport/link/tls/connect_private_key"))
    assert reader_key == generated.identities["robot-emulator"].private_key


def test_feed_refuses_every_put_and_the_controller_sends_none(
    generated: Generated,
) -> None:
    feed = zenoh.Config.from_file(generated.feed_config)
    controller = zenoh.Config.from_file(generated.controller_config)
    for zconfig, direction in ((feed, "ingress"), (controller, "egress")):
        rules = value(zconfig, "access_control/rules")
        allowed = {m for r in rules if direction in r["flows"] for m in r["messages"]}
        assert "put" not in allowed
        assert "declare_subscriber" in allowed
        assert all(r["permission"] == "allow" for r in rules)


def test_writes_inside_a_git_work_tree_when_allowed(tmp_path: Path) -> None:
    (tmp_path / ".git").mkdir()
    assert generate(tmp_path / "certs", allow_in_git=True).feed_config.exists()


def test_refuses_to_overwrite_unless_forced(tmp_path: Path) -> None:
    first = generate(tmp_path)
    before = first.ca_certificate.read_text()
    with pytest.raises(SecureConfigError, match="already holds"):
        generate(tmp_path)
    generate(tmp_path, force=True, keep_ca_key=True)
    assert first.ca_certificate.read_text() != before
    assert (tmp_path / "ca.key").exists()


def test_main_writes_then_refuses_to_overwrite_with_exit_codes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert zenoh_secure.main([str(tmp_path), "--port", "7600", "--reader", "r1"]) == 0
    out = capsys.readouterr().out
    assert "feed on tls/127.0.0.1:7600" in out
    assert "r1.json5" in out
    assert zenoh_secure.main([str(tmp_path)]) == 2  # already there
    assert "--force" in capsys.readouterr().err
