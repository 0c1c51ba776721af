"""The secure zenoh generator without openssl: configs, templates, refusals.

The certificates it makes (openssl) are in
tests/integration/test_zenoh_secure_certs.py, their effect on real sessions in
tests/integration/test_zenoh_access.py.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import pytest
import zenoh

from deploy import zenoh_secure
from deploy.zenoh_secure import (
    CONTROLLER_CN,
    FEED_CN,
    KEY_SCOPE,
    Identity,
    OpenSSLError,
    SecureConfigError,
    controller_settings,
    feed_settings,
    generate,
    tls_endpoint,
    write_json5,
)
from protocol.wire.keys import describe_key, feed_liveliness_key, scene_key

REPO = Path(__file__).resolve().parents[3]
TEMPLATES = REPO / "deploy/zenoh"
PLACEHOLDER = Path("/path/to/OUT_DIR")


def value(zconfig: zenoh.Config, key: str) -> Any:
    raw = zconfig.get_json(key)
    return json.loads(raw) if isinstance(raw, str) else raw


def flatten(settings: Mapping[str, Any], prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Key paths (``a/b/c``) and values of a nested settings dict.

    ``connect/retry`` is compared whole: zenoh answers no key below it.
    """
    for key, item in settings.items():
        path = f"{prefix}{key}"
        if isinstance(item, Mapping) and item and key != "retry":
            yield from flatten(item, f"{path}/")
        else:
            yield path, item


def test_key_scope_covers_every_swerve_key() -> None:
    scope = zenoh.KeyExpr(KEY_SCOPE)
    for key in (scene_key(), scene_key("cell7"), describe_key(), feed_liveliness_key()):
        assert scope.includes(zenoh.KeyExpr(key)), key


@pytest.mark.parametrize(
    ("template", "build"),
    [
        (
            "secure-feed.json5",
            lambda: feed_settings(
                PLACEHOLDER / "ca.pem",
                Identity(
                    FEED_CN,
                    PLACEHOLDER / f"{FEED_CN}.pem",
                    PLACEHOLDER / f"{FEED_CN}.key",
                ),
                ["tls/127.0.0.1:7447"],
            ),
        ),
        (
            "secure-controller.json5",
            lambda: controller_settings(
                PLACEHOLDER / "ca.pem",
                Identity(
                    CONTROLLER_CN,
                    PLACEHOLDER / f"{CONTROLLER_CN}.pem",
                    PLACEHOLDER / f"{CONTROLLER_CN}.key",
                ),
                ["tls/127.0.0.1:7447"],
            ),
        ),
    ],
)
def test_templates_match_the_generator(
    template: str, build: Any, tmp_path: Path
) -> None:
    """Every key the generator writes has the same value in the template."""
    settings = build()
    write_json5(tmp_path / "generated.json5", settings, "test")
    generated = zenoh.Config.from_file(tmp_path / "generated.json5")
    from_file = zenoh.Config.from_file(TEMPLATES / template)
    for key, _ in flatten(settings):
        assert value(from_file, key) == value(generated, key), key


def test_refuses_a_directory_inside_a_git_work_tree(tmp_path: Path) -> None:
    (tmp_path / ".git").mkdir()
    with pytest.raises(SecureConfigError, match="git work tree"):
        generate(tmp_path / "certs")
    assert not (tmp_path / "certs").exists()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"extra_cns": ["../etc"]}, "common name"),
        ({"extra_cns": [FEED_CN]}, "distinct"),
        ({"readers": ["ca"]}, "distinct"),
        ({"port": 0}, "port"),
        ({"days": 0}, "days"),
        ({"host": "tls/127.0.0.1"}, "host"),
    ],
)
def test_refuses_bad_arguments(
    tmp_path: Path, kwargs: dict[str, Any], match: str
) -> None:
    with pytest.raises(SecureConfigError, match=match):
        generate(tmp_path, **kwargs)


def test_missing_openssl_is_said_clearly(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setattr(shutil, "which", lambda _name: None)
    with pytest.raises(OpenSSLError, match="openssl command is not on PATH"):
        generate(tmp_path)
    assert zenoh_secure.main([str(tmp_path / "x")]) == 1
    assert "install OpenSSL" in capsys.readouterr().err


def test_ipv6_and_named_hosts() -> None:
    assert tls_endpoint("::1", 7447) == "tls/[::1]:7447"
    assert tls_endpoint("127.0.0.2", 1) == "tls/127.0.0.2:1"
    assert tls_endpoint("feed.local", 7447) == "tls/feed.local:7447"
