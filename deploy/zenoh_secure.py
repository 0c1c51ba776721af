"""Throwaway certificates and zenoh configs with mutual TLS and access control.

``python -m deploy.zenoh_secure OUT_DIR [--host 127.0.0.1] [--port 7447]``
writes into ``OUT_DIR``:

* ``ca.pem``: a fresh certificate authority (its key is deleted once it has
  signed, unless ``--keep-ca-key``), so nothing else can join later;
* ``obstacle-feed.{pem,key}`` and ``swerve-controller.{pem,key}``: one
  certificate per process, the common name (CN) being its identity in the
  access-control rules; ``--reader CN`` adds a process that may also
  subscribe (e.g. ``robot-emulator``), ``--extra-cn CN`` a certificate with
  no rights at all (tests use it for an intruder signed by the same CA);
* ``feed.json5`` and ``controller.json5`` (and ``<reader>.json5``): zenoh
  peers on ``tls/HOST:PORT`` only, mutual TLS, multicast scouting and gossip
  off, ``access_control`` with ``default_permission: deny``.

What the access control allows (deploy/zenoh/SECURITY.md has the why and
what was measured with zenoh 1.10.2): the feed sends scenes, its describe
replies and liveliness token under ``swerve/**`` only to the controller's CN
(and readers'), and accepts from them only subscriptions, queries and
liveliness interest; no one may put into the feed. The controller accepts
scenes only over a TLS link whose peer certificate has the feed's CN.

Keys and certificates are generated with the ``openssl`` command (no Python
dependency) and must never be committed: OUT_DIR inside a git work tree is
refused unless ``--allow-in-git``. Private keys are written mode 0600.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import os
import re
import secrets
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

from protocol.process.zenoh_settings import CONNECT_RETRY

__all__ = [
    "CONTROLLER_CN",
    "FEED_CN",
    "KEY_SCOPE",
    "Generated",
    "Identity",
    "OpenSSLError",
    "SecureConfigError",
    "controller_settings",
    "feed_settings",
    "generate",
    "main",
    "tls_endpoint",
    "write_json5",
]

FEED_CN: Final = "obstacle-feed"
CONTROLLER_CN: Final = "swerve-controller"
KEY_SCOPE: Final = "swerve/**"
"""Every swerve key (protocol.wire.keys puts them all under ``swerve/<cell>/``)."""
DEFAULT_PORT: Final = 7447
DEFAULT_DAYS: Final = 30

# What a reader (the controller) sends to the feed, and what comes back. The
# nine ACL message kinds of zenoh 1.10 split into these two directions; there
# is no "declare publisher" kind (a publisher is not announced on the wire).
READER_SENDS: Final = (
    "declare_subscriber",
    "query",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
FEED_SENDS: Final = (
    "put",
    "delete",
    "declare_queryable",
    "reply",
    "liveliness_token",
)

_CN_PATTERN: Final = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,63}")
_OPENSSL_TIMEOUT_S: Final = 30.0
_MAX_PORT: Final = 65535


class SecureConfigError(Exception):
    """The certificates or configs cannot be generated; the message says why."""


class OpenSSLError(SecureConfigError):
    """The openssl command is missing or failed."""


@dataclass(frozen=True, slots=True)
class Identity:
    """One process's certificate and private key (PEM files)."""

    cn: str
    certificate: Path
    private_key: Path


@dataclass(frozen=True, slots=True)
class Generated:
    """What :func:`generate` wrote."""

    out_dir: Path
    ca_certificate: Path
    identities: Mapping[str, Identity]
    configs: Mapping[str, Path] = field(default_factory=dict)
    """Config file by CN: the feed's, the controller's and each reader's."""
    endpoint: str = ""

    @property
    def feed_config(self) -> Path:
        """``feed.json5``."""
        return self.configs[FEED_CN]

    @property
    def controller_config(self) -> Path:
        """``controller.json5``."""
        return self.configs[CONTROLLER_CN]


# ------------------------------------------------------------------ openssl
def _openssl() -> str:
    path = shutil.which("openssl")
    if path is None:
        raise OpenSSLError(
            "the openssl command is not on PATH; install OpenSSL 3 "
            "(e.g. apt-get install openssl) to generate certificates"
        )
    return path


def _run(openssl: str, *args: str) -> None:
    try:
        subprocess.run(
            [openssl, *args],
            check=True,
            capture_output=True,
            text=True,
            timeout=_OPENSSL_TIMEOUT_S,
        )
    except subprocess.CalledProcessError as exc:
        raise OpenSSLError(
            f"openssl {args[0]} failed ({exc.returncode}): {exc.stderr.strip()}"
        ) from None
    except subprocess.TimeoutExpired:
        raise OpenSSLError(f"openssl {args[0]} did not finish") from None


def _new_key(openssl: str, path: Path) -> None:
    # P-256 in PKCS#8: what rustls (zenoh's TLS) loads without conversion.
    _run(
        openssl,
        "genpkey",
        "-algorithm",
        "EC",
        "-pkeyopt",
        "ec_paramgen_curve:P-256",
        "-out",
        str(path),
    )
    path.chmod(0o600)


def _make_ca(openssl: str, out_dir: Path, days: int) -> tuple[Path, Path]:
    cert, key = out_dir / "ca.pem", out_dir / "ca.key"
    _new_key(openssl, key)
    _run(
        openssl,
        "req",
        "-x509",
        "-new",
        "-key",
        str(key),
        "-sha256",
        "-days",
        str(days),
        "-subj",
        f"/CN=swerve-zenoh-ca-{secrets.token_hex(4)}",
        "-addext",
        "basicConstraints=critical,CA:TRUE,pathlen:0",
        "-addext",
        "keyUsage=critical,keyCertSign,cRLSign",
        "-out",
        str(cert),
    )
    return cert, key


def _subject_alt_names(host: str, cn: str) -> str:
    try:
        ipaddress.ip_address(host)
    except ValueError:
        names = [f"DNS:{host}"]
    else:
        names = [f"IP:{host}"]
    # The endpoint's host is what zenoh checks (verify_name_on_connect); the
    # CN as a DNS name too lets a deployment dial the process by that name.
    if f"DNS:{cn}" not in names:
        names.append(f"DNS:{cn}")
    return ",".join(names)


def _issue(
    openssl: str,
    out_dir: Path,
    ca: tuple[Path, Path],
    cn: str,
    *,
    host: str,
    days: int,
) -> Identity:
    cert, key = out_dir / f"{cn}.pem", out_dir / f"{cn}.key"
    _new_key(openssl, key)
    with tempfile.TemporaryDirectory(prefix="swerve-csr-") as tmp:
        csr, ext = Path(tmp) / "req.csr", Path(tmp) / "ext.cnf"
        _run(
            openssl,
            "req",
            "-new",
            "-key",
            str(key),
            "-subj",
            f"/CN={cn}",
            "-out",
            str(csr),
        )
        # Both usages: each process may listen (server) or connect (client).
        ext.write_text(
            "basicConstraints=critical,CA:FALSE\n"
            "keyUsage=critical,digitalSignature\n"
            "extendedKeyUsage=serverAuth,clientAuth\n"
            f"subjectAltName={_subject_alt_names(host, cn)}\n",
            encoding="ascii",
        )
        _run(
            openssl,
            "x509",
            "-req",
            "-in",
            str(csr),
            "-CA",
            str(ca[0]),
            "-CAkey",
            str(ca[1]),
            "-set_serial",
            f"0x{secrets.token_hex(16)}",
            "-days",
            str(days),
            "-sha256",
            "-extfile",
            str(ext),
            "-out",
            str(cert),
        )
    return Identity(cn, cert, key)


# ------------------------------------------------------------------ configs
def tls_endpoint(host: str, port: int) -> str:
    """``tls/HOST:PORT`` (IPv6 addresses in brackets)."""
    try:
        is_v6 = isinstance(ipaddress.ip_address(host), ipaddress.IPv6Address)
    except ValueError:
        is_v6 = False
    return f"tls/[{host}]:{port}" if is_v6 else f"tls/{host}:{port}"


def _tls(ca: Path, identity: Identity) -> dict[str, Any]:
    return {
        "root_ca_certificate": str(ca),
        # The same certificate either way: a feed told to --connect, or a
        # controller given a listener, still authenticates both ends.
        "listen_private_key": str(identity.private_key),
        "listen_certificate": str(identity.certificate),
        "connect_private_key": str(identity.private_key),
        "connect_certificate": str(identity.certificate),
        # Listeners demand a client certificate signed by ``ca``; without it
        # cert_common_names could not name the connecting process.
        "enable_mtls": True,
        # The connecting side checks the listener's certificate names the
        # endpoint's host (the SAN), not merely that the CA signed it.
        "verify_name_on_connect": True,
    }


def _peer(
    ca: Path,
    identity: Identity,
    listen: Sequence[str],
    connect: Sequence[str],
    access_control: Mapping[str, Any],
) -> dict[str, Any]:
    return {
        "mode": "peer",
        "listen": {"endpoints": list(listen), "exit_on_failure": True},
        "connect": {
            "endpoints": list(connect),
            "exit_on_failure": False,
            "retry": dict(CONNECT_RETRY),
        },
        # Multicast would find (and link) any zenoh process on the LAN; gossip
        # would tell whoever links the listeners of the others. Neither is
        # needed with explicit endpoints.
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            # As deploy/zenoh/peer.json5; also measured over TLS with ACL on.
            "unicast": {"lowlatency": True, "qos": {"enabled": False}},
            "link": {"tx": {"lease": 1000}, "tls": _tls(ca, identity)},
        },
        "access_control": dict(access_control),
    }


def _acl(
    enabled: bool,
    subject_id: str,
    cns: Iterable[str],
    sends: Sequence[str],
    receives: Sequence[str],
) -> dict[str, Any]:
    return {
        "enabled": enabled,
        "default_permission": "deny",
        "rules": [
            {
                "id": "out",
                "permission": "allow",
                "flows": ["egress"],
                "messages": list(sends),
                "key_exprs": [KEY_SCOPE],
            },
            {
                "id": "in",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": list(receives),
                "key_exprs": [KEY_SCOPE],
            },
        ],
        # A CN exists only on a TLS link; link_protocols says so explicitly,
        # so an added tcp endpoint can never match this subject.
        "subjects": [
            {
                "id": subject_id,
                "cert_common_names": sorted(set(cns)),
                "link_protocols": ["tls"],
            }
        ],
        "policies": [
            {
                "id": f"{subject_id}-only",
                "rules": ["out", "in"],
                "subjects": [subject_id],
            }
        ],
    }


def feed_settings(
    ca: Path,
    identity: Identity,
    listen: Sequence[str],
    readers: Iterable[str] = (CONTROLLER_CN,),
    *,
    acl: bool = True,
) -> dict[str, Any]:
    """The feed's zenoh config: listens, serves only ``readers``' CNs.

    Args:
        ca: The CA certificate every peer must be signed by.
        identity: The feed's certificate and key.
        listen: Its listen endpoints (``tls/...``).
        readers: CNs allowed to subscribe, query and watch liveliness.
        acl: Write ``access_control/enabled`` as given (tests turn it off to
            show what it prevents).
    """
    return _peer(
        ca,
        identity,
        listen,
        (),
        _acl(acl, "readers", readers, FEED_SENDS, READER_SENDS),
    )


def controller_settings(
    ca: Path,
    identity: Identity,
    connect: Sequence[str],
    feed_cn: str = FEED_CN,
    *,
    acl: bool = True,
) -> dict[str, Any]:
    """A reader's zenoh config: connects to the feed, listens nowhere.

    Args:
        ca: The CA certificate every peer must be signed by.
        identity: The reader's certificate and key.
        connect: The feed's endpoints.
        feed_cn: The only CN whose scenes are accepted.
        acl: Write ``access_control/enabled`` as given.
    """
    settings = _peer(
        ca,
        identity,
        (),
        connect,
        _acl(acl, "feed", (feed_cn,), READER_SENDS, FEED_SENDS),
    )
    # Open at once instead of waiting 500 ms for peers (as the embedded
    # subscriber settings, protocol.process.zenoh_settings.subscriber_settings).
    settings["scouting"]["delay"] = 0
    return settings


def write_json5(path: Path, settings: Mapping[str, Any], header: str) -> None:
    """Write ``settings`` as JSON (valid json5) after ``//`` comment lines."""
    comments = "".join(f"// {line}".rstrip() + "\n" for line in header.splitlines())
    path.write_text(comments + json.dumps(settings, indent=2) + "\n", encoding="utf-8")


# ------------------------------------------------------------------ generate
def _git_work_tree(path: Path) -> Path | None:
    for parent in (path, *path.parents):
        if (parent / ".git").exists():
            return parent
    return None


def _check_cn(cn: str) -> str:
    if not _CN_PATTERN.fullmatch(cn):
        raise SecureConfigError(
            f"common name {cn!r}: letters, digits, '.', '_' and '-' only "
            "(it is also a file name)"
        )
    return cn


def generate(
    out_dir: str | Path,
    *,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    readers: Sequence[str] = (),
    extra_cns: Sequence[str] = (),
    days: int = DEFAULT_DAYS,
    keep_ca_key: bool = False,
    force: bool = False,
    allow_in_git: bool = False,
) -> Generated:
    """Write a CA, certificates and the zenoh configs into ``out_dir``.

    Args:
        out_dir: Created if missing.
        host: The feed's address (goes into the endpoint and every SAN).
        port: The feed's TLS port.
        readers: More CNs allowed to subscribe, each with ``<cn>.json5``.
        extra_cns: CNs that get a certificate and no rights.
        days: Certificate validity [days].
        keep_ca_key: Keep ``ca.key`` (to issue more later) instead of
            deleting it after signing.
        force: Overwrite files from an earlier run.
        allow_in_git: Write inside a git work tree anyway.

    Raises:
        SecureConfigError: openssl is missing or fails, a name is invalid,
            ``out_dir`` is inside a git work tree or holds earlier output.
    """
    if not 0 < port <= _MAX_PORT:
        raise SecureConfigError(f"port must be in 1..65535, got {port}")
    if days <= 0:
        raise SecureConfigError(f"days must be > 0, got {days}")
    if not host or any(c in host for c in "/[]# "):
        raise SecureConfigError(f"not a host name or address: {host!r}")
    fixed = (FEED_CN, CONTROLLER_CN)
    names = [*fixed, *readers, *extra_cns]
    for cn in names:
        _check_cn(cn)
    if len(set(names)) != len(names) or "ca" in names:
        raise SecureConfigError(f"common names must be distinct and not 'ca': {names}")
    out = Path(out_dir).resolve()
    repo = _git_work_tree(out)
    if repo is not None and not allow_in_git:
        raise SecureConfigError(
            f"{out} is inside the git work tree {repo}: private keys must never "
            "be committed; choose a directory outside it (or --allow-in-git)"
        )
    openssl = _openssl()
    config_names = {FEED_CN: "feed.json5", CONTROLLER_CN: "controller.json5"}
    config_names.update({cn: f"{cn}.json5" for cn in readers})
    outputs = [
        "ca.pem",
        "ca.key",
        *config_names.values(),
        *(f"{cn}.{ext}" for cn in names for ext in ("pem", "key")),
    ]
    out.mkdir(parents=True, exist_ok=True)
    existing = [name for name in outputs if (out / name).exists()]
    if existing and not force:
        raise SecureConfigError(
            f"{out} already holds {', '.join(existing)} (--force to overwrite)"
        )
    for name in existing:
        (out / name).unlink()
    ca = _make_ca(openssl, out, days)
    try:
        identities = {
            cn: _issue(openssl, out, ca, cn, host=host, days=days) for cn in names
        }
    finally:
        if not keep_ca_key:
            ca[1].unlink()
    endpoint = tls_endpoint(host, port)
    header = (
        "Generated by python -m deploy.zenoh_secure (zenoh 1.10): mutual TLS and\n"
        "access control, see deploy/zenoh/SECURITY.md and the commented\n"
        "templates deploy/zenoh/secure-*.json5. Throwaway certificates: never\n"
        "commit this directory."
    )
    configs: dict[str, Path] = {}
    feed = feed_settings(
        ca[0], identities[FEED_CN], [endpoint], [CONTROLLER_CN, *readers]
    )
    configs[FEED_CN] = out / config_names[FEED_CN]
    write_json5(configs[FEED_CN], feed, header)
    for cn in (CONTROLLER_CN, *readers):
        configs[cn] = out / config_names[cn]
        write_json5(
            configs[cn], controller_settings(ca[0], identities[cn], [endpoint]), header
        )
    return Generated(out, ca[0], identities, configs, endpoint)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m deploy.zenoh_secure",
        description="Generate a throwaway CA, certificates (openssl) and zenoh "
        "json5 configs for the feed and the controller: TLS with mutual "
        "authentication, no scouting, access control by certificate CN.",
        epilog="then:  python -m obstacle_feed --zenoh-config OUT_DIR/feed.json5\n"
        "       python -m controller --zenoh-config OUT_DIR/controller.json5\n"
        "Exit codes: 0 written, 1 openssl missing or failed, 2 bad usage.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("out_dir", metavar="OUT_DIR", help="where to write (created)")
    p.add_argument("--host", default="127.0.0.1", help="the feed's address")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="the feed's TLS port")
    p.add_argument(
        "--reader",
        action="append",
        default=[],
        metavar="CN",
        help="another process allowed to subscribe (gets CN.json5), repeatable",
    )
    p.add_argument(
        "--extra-cn",
        action="append",
        default=[],
        metavar="CN",
        help="a certificate from the same CA with no rights, repeatable",
    )
    p.add_argument("--days", type=int, default=DEFAULT_DAYS, help="validity [days]")
    p.add_argument(
        "--keep-ca-key", action="store_true", help="keep ca.key (default: deleted)"
    )
    p.add_argument("--force", action="store_true", help="overwrite earlier output")
    p.add_argument(
        "--allow-in-git",
        action="store_true",
        help="write inside a git work tree anyway (keys must not be committed)",
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Generate; 0 written, 1 openssl missing or failed, 2 bad arguments."""
    args = _parser().parse_args(argv)
    # Keys, and whatever openssl writes, readable by us only; the caller's
    # umask comes back after (main may run inside another program).
    umask = os.umask(0o077)
    try:
        result = generate(
            args.out_dir,
            host=args.host,
            port=args.port,
            readers=args.reader,
            extra_cns=args.extra_cn,
            days=args.days,
            keep_ca_key=args.keep_ca_key,
            force=args.force,
            allow_in_git=args.allow_in_git,
        )
    except OpenSSLError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 1
    except SecureConfigError as exc:
        sys.stderr.write(f"error: {exc}\n")
        return 2
    finally:
        os.umask(umask)
    lines = [f"wrote {result.out_dir}: feed on {result.endpoint}"]
    lines += [f"  {cn}: {path}" for cn, path in result.configs.items()]
    lines += [f"  {cn}: certificate only, no rights" for cn in args.extra_cn]
    sys.stdout.write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
