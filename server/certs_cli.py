"""Make a lab's TLS certificates for Zenoh: a CA, the router's certificate and one per process.

Writes into --out DIR (created if missing):

  ca.pem, ca.key            the lab's certificate authority (keep ca.key offline once done)
  router.pem, router.key    the router's certificate; its names (SANs) are the --router-host values
  NAME.pem, NAME.key        one client certificate per --client NAME, with common name (CN) NAME;
                            the ACL in configs/zenoh/router-acl.json5 matches these names
  router-acl-RIG.json5      with --rig CONFIG (repeatable): a router config (mutual TLS + ACL) for
                            those rigs only, each arm's certificate tied to its own arm's keys
                            (server/zenoh_acl.py); the arms' certificates are made too

Keys are written with mode 0600 and never printed. Existing files are refused unless
--force. Paths inside configs/zenoh/*.json5 are relative to the config file's directory
and expect DIR to be configs/zenoh/certs (or pass absolute paths with -o, see docs/security.md).

Example:  igbt certs --out configs/zenoh/certs --router-host localhost --router-host 192.0.2.10
          igbt certs --out configs/zenoh/certs --rig configs/aloha.toml   # + router-acl-aloha.json5
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
from pathlib import Path

import msgspec

from agents import cli_types, resources
from agents.errors import ConfigError

DEFAULT_CLIENTS = ("leader", "follower", "coordinator", "ui", "recorder", "sim", "viewer", "replay")
"""The process names a rig uses (the subjects of configs/zenoh/router-acl.json5)."""
ROLE_CLIENTS = ("coordinator", "ui", "recorder", "sim", "viewer", "replay")
"""The default names with --rig: the roles; the rigs' arms are added."""
DEFAULT_ROUTER_HOSTS = ("localhost", "127.0.0.1")
DEFAULT_CA_NAME = "igbt lab CA"
DEFAULT_DAYS = 825


class CertsConfig(msgspec.Struct, frozen=True, kw_only=True):
    out: str
    ca_name: str = DEFAULT_CA_NAME
    router_hosts: tuple[str, ...] = DEFAULT_ROUTER_HOSTS
    clients: tuple[str, ...] = DEFAULT_CLIENTS
    days: int = DEFAULT_DAYS
    force: bool = False
    rigs: tuple[str, ...] = ()
    """Rig configs: write router-acl-<rigs>.json5 for them and a certificate per arm."""
    templates: bool = False
    """Also copy the shipped Zenoh configs into ``out``, reading the certificates beside them."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        type=cli_types.folder_path,
        help="directory to write into (e.g. configs/zenoh/certs)",
    )
    p.add_argument("--ca-name", default=DEFAULT_CA_NAME, metavar="NAME", help="the CA's common name")
    p.add_argument(
        "--router-host",
        action="append",
        dest="router_hosts",
        metavar="HOST",
        help="a host name or IP address the router is reached at (repeatable; default localhost and 127.0.0.1)",
    )
    p.add_argument(
        "--client",
        action="append",
        dest="clients",
        metavar="NAME",
        help=f"a client certificate to make, CN = NAME (repeatable; default {', '.join(DEFAULT_CLIENTS)})",
    )
    p.add_argument(
        "--days", type=cli_types.positive_int, default=DEFAULT_DAYS, help="validity in days (default %(default)s)"
    )
    p.add_argument("--force", action="store_true", help="overwrite existing files")
    p.add_argument(
        "--rig",
        action="append",
        dest="rigs",
        metavar="CONFIG",
        help="a rig config (repeatable): also write DIR/router-acl-RIG.json5, a router config whose "
        "ACL ties each of the rig's arms to its own keys, and a certificate per arm",
    )
    p.add_argument(
        "--templates",
        action="store_true",
        help="also copy the shipped Zenoh configs (client-*.json5, router-*.json5) into DIR, reading "
        "the certificates beside them: the way in for a wheel install, whose configs/zenoh/ "
        "sits inside the installed package",
    )


def run(args: argparse.Namespace) -> int:
    rigs = tuple(args.rigs or ())
    cfg = CertsConfig(
        out=args.out,
        ca_name=args.ca_name,
        router_hosts=tuple(args.router_hosts or DEFAULT_ROUTER_HOSTS),
        clients=tuple(args.clients or (ROLE_CLIENTS if rigs else DEFAULT_CLIENTS)),
        days=args.days,
        force=args.force,
        rigs=rigs,
        templates=args.templates,
    )
    for line in main(cfg):
        print(line)
    return 0


def _imports():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ConfigError(
            f"igbt certs needs the 'cryptography' package ({exc}): `.venv/bin/pip install cryptography`"
        ) from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _san(host: str):
    x509 = _imports()[0]
    try:
        return x509.IPAddress(ipaddress.ip_address(host))
    except ValueError:
        return x509.DNSName(host)


def _write(path: Path, data: bytes, secret: bool) -> None:
    # O_EXCL: never follow a planted file; the mode is set at creation, before any byte is written.
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL
    if path.exists():
        path.unlink()
    fd = os.open(path, flags, 0o600 if secret else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    if secret:
        os.chmod(path, 0o600)


def main(cfg: CertsConfig) -> list[str]:
    """Write the files; return the lines to print (file names and which config reads them)."""
    x509, hashes, serialization, ec, EKU, NameOID = _imports()
    if cfg.days < 1:
        raise ConfigError(f"--days {cfg.days}: a certificate must be valid for at least one day")
    if not cfg.router_hosts:
        raise ConfigError("at least one --router-host is needed (the name or IP the clients connect to)")
    acl_file, acl_text = None, None
    if cfg.rigs:
        from agents.config import load_rig
        from server.zenoh_acl import router_acl_json5

        rigs = [load_rig(r) for r in cfg.rigs]
        arms = {rig.name: list(rig.arms) for rig in rigs}
        acl_file = f"router-acl-{'+'.join(arms)}.json5"
        acl_text = router_acl_json5(arms, certs_dir=".", how=f" (igbt certs --rig: {', '.join(cfg.rigs)})")
        names = list(dict.fromkeys([*cfg.clients, *(a for rig in rigs for a in rig.arms)]))
    else:
        names = list(dict.fromkeys(cfg.clients))
    bad = [n for n in names if not n or n in ("ca", "router") or "/" in n or n.startswith(".")]
    if bad:
        raise ConfigError(
            f"client names {bad} are not usable file names (or clash with ca/router): "
            "pick plain names such as leader, follower, coordinator, ui"
        )
    out = Path(cfg.out)
    files = ["ca.pem", "ca.key", "router.pem", "router.key"] + [f"{n}{s}" for n in names for s in (".pem", ".key")]
    files += [acl_file] if acl_file else []
    files += _template_names() if cfg.templates else []
    existing = [f for f in files if (out / f).exists()]
    if existing and not cfg.force:
        raise ConfigError(
            f"{out} already holds {', '.join(existing)}: refusing to overwrite them "
            "(pass --force to replace them; every process then needs the new files)"
        )
    out.mkdir(parents=True, exist_ok=True)

    now = dt.datetime.now(dt.timezone.utc)
    start, end = now - dt.timedelta(minutes=5), now + dt.timedelta(days=cfg.days)

    def key():
        return ec.generate_private_key(ec.SECP256R1())

    def pem_key(k) -> bytes:
        return k.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )

    def name(cn: str):
        return x509.Name(
            [x509.NameAttribute(NameOID.COMMON_NAME, cn), x509.NameAttribute(NameOID.ORGANIZATION_NAME, "igbt-teleop")]
        )

    ca_key = key()
    ca_name = name(cfg.ca_name)
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
        .sign(ca_key, hashes.SHA256())
    )

    def leaf(cn: str, hosts: tuple[str, ...], usage) -> tuple[bytes, bytes]:
        k = key()
        b = (
            x509.CertificateBuilder()
            .subject_name(name(cn))
            .issuer_name(ca_name)
            .public_key(k.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_encipherment=False,
                    content_commitment=False,
                    data_encipherment=False,
                    key_agreement=True,
                    key_cert_sign=False,
                    crl_sign=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.ExtendedKeyUsage(usage), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
        )
        if hosts:
            b = b.add_extension(x509.SubjectAlternativeName([_san(h) for h in hosts]), critical=False)
        cert = b.sign(ca_key, hashes.SHA256())
        return cert.public_bytes(serialization.Encoding.PEM), pem_key(k)

    _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), secret=False)
    _write(out / "ca.key", pem_key(ca_key), secret=True)
    # The router also connects out (router to router) with the same identity, hence both usages.
    r_pem, r_key = leaf("router", cfg.router_hosts, [EKU.SERVER_AUTH, EKU.CLIENT_AUTH])
    _write(out / "router.pem", r_pem, secret=False)
    _write(out / "router.key", r_key, secret=True)
    for n in names:
        c_pem, c_key = leaf(n, (), [EKU.CLIENT_AUTH])
        _write(out / f"{n}.pem", c_pem, secret=False)
        _write(out / f"{n}.key", c_key, secret=True)

    if acl_file and acl_text:
        _write(out / acl_file, acl_text.encode(), secret=False)
    routers = "router-tls.json5, router-mtls.json5, router-usrpwd.json5, router-acl.json5"
    routers += f", {acl_file}" if acl_file else ""
    lines = [
        f"[certs] wrote into {out} (keys mode 0600, never printed; valid {cfg.days} days; "
        f"router names {', '.join(cfg.router_hosts)}):",
        "  ca.pem          root_ca_certificate of every configs/zenoh/*.json5 (copy it to every machine)",
        "  ca.key          signs certificates; only `igbt certs` needs it: keep it off the lab machines",
        f"  router.pem      listen_certificate of {routers}",
        "  router.key      listen_private_key of the same (on the router's machine only)",
    ]
    for n in names:
        lines.append(f"  {n + '.pem':<15} connect_certificate of the '{n}' process (client-mtls.json5 + -o; CN {n})")
        lines.append(f"  {n + '.key':<15} connect_private_key of the same (on that process's machine only)")
    if acl_file:
        lines.append(
            f"  {acl_file}  the router config for {', '.join(arms)}: mutual TLS + an ACL that lets each arm's "
            f"certificate publish only its own state (igbt router --zenoh-config {out / acl_file})"
        )
    if cfg.templates:
        copied = _copy_templates(out)
        lines.append(
            f"  {', '.join(copied)}: the shipped Zenoh configs, reading the files above beside them "
            f"(e.g. igbt router --zenoh-config {out / 'router-mtls.json5'})"
        )
    else:
        lines.append(
            "  configs/zenoh/*.json5 read certs/ next to themselves, i.e. configs/zenoh/certs/; elsewhere "
            "(a wheel install), add --templates to copy them beside DIR, or give absolute paths with -o "
            "(docs/security.md)"
        )
    return lines


def _template_names() -> list[str]:
    return sorted(p.name for p in (resources.configs_dir() / "zenoh").glob("*.json5"))


def _copy_templates(out: Path) -> list[str]:
    """The shipped configs/zenoh/*.json5 into ``out`` (checked for overwrites before anything is
    written), their ``certs/`` paths made ``./``."""
    copied = []
    for name in _template_names():
        template = resources.zenoh_template(name)
        target = out / name
        text = template.read_text().replace('"certs/', '"./')
        _write(target, text.encode(), secret=False)
        copied.append(template.name)
    return copied
