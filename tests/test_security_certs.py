"""`igbt certs` (server/certs_cli.py) and the secrets handling of agents/zenoh_session.py.

The certificates are checked with `cryptography` itself (names, SANs, the CA signature, key usage);
the files' modes and the refusal to overwrite are checked on disk; the config loader's relative
paths and environment credentials are checked on the zenoh.Config it builds.
"""

from __future__ import annotations

import json
import shutil
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from agents.errors import ConfigError, IgbtError
from agents.zenoh_session import ZenohConfig, build_config, credentials, open_session
from server import cli
from server.certs_cli import CertsConfig
from server.certs_cli import main as make_certs

CONFIGS = Path(__file__).resolve().parent.parent / "configs" / "zenoh"


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def cn(cert: x509.Certificate) -> str:
    value = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
    assert isinstance(value, str)  # a CN is a string (bytes only for a few binary OIDs)
    return value


def test_certs_makes_a_ca_a_router_and_one_client_per_name_signed_by_it(tmp_path):
    lines = make_certs(
        CertsConfig(out=str(tmp_path), router_hosts=("lab-pc", "192.0.2.10"), clients=("leader", "ui"), days=30)
    )
    ca, router = load(tmp_path / "ca.pem"), load(tmp_path / "router.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    sans = router.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert sans.get_values_for_type(x509.DNSName) == ["lab-pc"]
    assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["192.0.2.10"]
    for name in ("router", "leader", "ui"):
        cert = load(tmp_path / f"{name}.pem")
        assert cn(cert) == name
        cert.verify_directly_issued_by(ca)  # raises if not signed by the lab CA
        assert (cert.not_valid_after_utc - cert.not_valid_before_utc).days in (30, 29)
    eku = load(tmp_path / "leader.pem").extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
    assert list(eku) == [ExtendedKeyUsageOID.CLIENT_AUTH]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"{n}.{s}" for n in ("ca", "router", "leader", "ui") for s in ("pem", "key")
    )
    for key in tmp_path.glob("*.key"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
        k = key.read_bytes()
        assert b"PRIVATE KEY" in k and not any(k.decode() in line for line in lines)
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    assert isinstance(load_pem_private_key((tmp_path / "ui.key").read_bytes(), None), ec.EllipticCurvePrivateKey)
    text = "\n".join(lines)
    assert "ui.pem" in text and "router-acl.json5" in text and "client-mtls.json5" in text


def test_certs_refuses_to_overwrite_unless_forced_and_rejects_bad_names(tmp_path):
    make_certs(CertsConfig(out=str(tmp_path), clients=("ui",)))
    before = (tmp_path / "ca.pem").read_bytes()
    with pytest.raises(ConfigError, match=r"refusing to overwrite.*--force"):
        make_certs(CertsConfig(out=str(tmp_path), clients=("ui",)))
    assert (tmp_path / "ca.pem").read_bytes() == before
    make_certs(CertsConfig(out=str(tmp_path), clients=("ui",), force=True))
    assert (tmp_path / "ca.pem").read_bytes() != before
    assert stat.S_IMODE((tmp_path / "ca.key").stat().st_mode) == 0o600
    for bad in ("../evil", "router", ""):
        with pytest.raises(ConfigError, match="not usable"):
            make_certs(CertsConfig(out=str(tmp_path / "x"), clients=(bad,)))


def test_igbt_certs_command_prints_what_it_wrote_and_never_a_key(tmp_path, capsys):
    assert cli.main(["certs", "--out", str(tmp_path / "c"), "--client", "viewer", "--router-host", "lab-pc"]) == 0
    out = capsys.readouterr().out
    assert "viewer.pem" in out and "lab-pc" in out and "PRIVATE KEY" not in out
    assert cli.main(["certs", "--out", str(tmp_path / "c"), "--client", "viewer"]) == 1  # exists: refused
    assert "refusing to overwrite" in capsys.readouterr().err


def test_shipped_configs_parse_and_their_relative_paths_follow_the_file(tmp_path):
    for f in CONFIGS.glob("*.json5"):
        shutil.copy(f, tmp_path)
    assert len(list(tmp_path.glob("*.json5"))) == 7
    conf = build_config(ZenohConfig(mode="router", config_file=str(tmp_path / "router-acl.json5")))
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == str(tmp_path / "certs" / "ca.pem")
    assert tls["listen_private_key"] == str(tmp_path / "certs" / "router.key")
    assert tls["enable_mtls"] is True
    acl = json.loads(conf.get_json("access_control"))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["id"] for s in acl["subjects"]} >= {"arm-leader", "arm-follower", "coordinator", "ui", "viewer"}
    # A client config keeps its own endpoint when no --connect is given; --connect replaces it.
    c = build_config(ZenohConfig(config_file=str(tmp_path / "client-mtls.json5")))
    assert json.loads(c.get_json("connect/endpoints")) == ["tls/localhost:7447"]
    c = build_config(ZenohConfig(config_file=str(tmp_path / "client-mtls.json5"), connect=("tls/lab-pc:7447",)))
    assert json.loads(c.get_json("connect/endpoints")) == ["tls/lab-pc:7447"]
    # -o overrides are taken as given (relative to the working directory, as Zenoh does).
    c = build_config(
        ZenohConfig(
            config_file=str(tmp_path / "client-mtls.json5"),
            overrides=('transport/link/tls/connect_certificate:"/abs/ui.pem"',),
        )
    )
    assert json.loads(c.get_json("transport/link/tls/connect_certificate")) == "/abs/ui.pem"
    usr = build_config(ZenohConfig(mode="router", config_file=str(tmp_path / "router-usrpwd.json5")))
    assert json.loads(usr.get_json("transport/auth/usrpwd/dictionary_file")) == str(tmp_path / "certs" / "users.txt")


def test_credentials_come_from_the_environment_and_never_from_argv(tmp_path):
    assert credentials({}) is None
    assert credentials({"IGBT_ZENOH_USER": "ui", "IGBT_ZENOH_PASSWORD": "pw1"}) == ("ui", "pw1")
    (tmp_path / "pw").write_text("pw2\n")
    assert credentials({"IGBT_ZENOH_USER": "ui", "IGBT_ZENOH_PASSWORD_FILE": str(tmp_path / "pw")}) == ("ui", "pw2")
    with pytest.raises(ConfigError, match="needs both"):
        credentials({"IGBT_ZENOH_USER": "ui"})
    with pytest.raises(ConfigError, match="could not be read") as e:
        credentials({"IGBT_ZENOH_USER": "ui", "IGBT_ZENOH_PASSWORD_FILE": str(tmp_path / "missing")})
    conf = build_config(ZenohConfig(), env={"IGBT_ZENOH_USER": "ui", "IGBT_ZENOH_PASSWORD": "s3cret"})
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "ui"
    assert json.loads(conf.get_json("transport/auth/usrpwd/password")) == "s3cret"
    with pytest.raises(ConfigError, match="IGBT_ZENOH_PASSWORD") as e:
        build_config(ZenohConfig(overrides=('transport/auth/usrpwd/password:"s3cret"',)), env={})
    assert "s3cret" not in str(e.value)


def test_a_failed_session_does_not_echo_the_password(monkeypatch):
    monkeypatch.setenv("IGBT_ZENOH_USER", "ui")
    monkeypatch.setenv("IGBT_ZENOH_PASSWORD", "pw-visible-nowhere")
    with pytest.raises(IgbtError) as e:  # nothing listens on port 1
        open_session(ZenohConfig(connect=("tcp/127.0.0.1:1",), overrides=("scouting/timeout:200",)))
    assert "could not open a Zenoh session" in str(e.value) and "pw-visible-nowhere" not in str(e.value)


def test_the_shipped_acl_is_what_the_generator_writes():
    """configs/zenoh/router-acl.json5 comes from server/zenoh_acl.py (python -m server.zenoh_acl);
    an edit by hand would drift from the per-rig ACLs `igbt certs --rig` writes."""
    from server.zenoh_acl import shipped_router_acl

    assert (CONFIGS / "router-acl.json5").read_text() == shipped_router_acl(), (
        "regenerate it: .venv/bin/python -m server.zenoh_acl > configs/zenoh/router-acl.json5"
    )


def test_every_shipped_arm_has_its_own_subject_in_the_shipped_acl():
    from agents.config import load_rig
    from server.zenoh_acl import SHIPPED_ARMS, access_control

    arms = {a for p in (CONFIGS.parent).glob("*.toml") for a in load_rig(p).arms}
    assert arms == set(SHIPPED_ARMS)
    acl = access_control({"*": SHIPPED_ARMS})
    for arm in arms:
        rules = {r["id"]: r for r in acl["rules"]}
        policy = next(p for p in acl["policies"] if p["subjects"] == [f"arm-{arm}"])
        puts = [
            k
            for rid in policy["rules"]
            for k in rules[rid]["key_exprs"]
            if rules[rid]["flows"] == ["ingress"] and "put" in rules[rid]["messages"]
        ]
        assert puts == [f"igbt/*/{arm}/state"], (arm, puts)


def test_certs_with_a_rig_writes_its_acl_and_a_certificate_per_arm(tmp_path):
    rig = CONFIGS.parent / "aloha.toml"
    lines = make_certs(CertsConfig(out=str(tmp_path), clients=("coordinator", "ui"), rigs=(str(rig),)))
    acl_path = tmp_path / "router-acl-aloha.json5"
    assert acl_path.is_file() and "router-acl-aloha.json5" in "\n".join(lines)
    for arm in ("left_leader", "left_follower", "right_leader", "right_follower", "coordinator", "ui"):
        assert cn(load(tmp_path / f"{arm}.pem")) == arm
    text = acl_path.read_text()
    assert '"igbt/aloha/left_leader/state"' in text and "igbt/*/" not in text
    assert '"root_ca_certificate": "ca.pem"' in text  # next to the certificates
    import zenoh

    zenoh.Config.from_file(str(acl_path))  # zenoh accepts it
    with pytest.raises(ConfigError, match="refusing to overwrite"):
        make_certs(CertsConfig(out=str(tmp_path), rigs=(str(rig),)))


def test_an_arm_named_like_a_role_is_refused():
    from server.zenoh_acl import access_control

    with pytest.raises(ConfigError, match="arm 'coordinator' has the name of the 'coordinator' role"):
        access_control({"r": ["leader", "coordinator"]})


def test_certs_with_templates_writes_zenoh_configs_that_read_the_files_beside_them(tmp_path, capsys):
    """A wheel install's configs/zenoh/ sits inside site-packages: --templates copies the shipped
    configs next to the certificates, and every file path in them then names a file that exists."""
    out = tmp_path / "lab"
    assert cli.main(["certs", "--out", str(out), "--templates"]) == 0
    assert "router-mtls.json5" in capsys.readouterr().out
    assert sorted(p.name for p in out.glob("*.json5")) == sorted(p.name for p in CONFIGS.glob("*.json5"))
    router = build_config(ZenohConfig(mode="router", config_file=str(out / "router-mtls.json5")))
    tls = json.loads(router.get_json("transport/link/tls"))
    for key in ("root_ca_certificate", "listen_certificate", "listen_private_key"):
        assert Path(tls[key]).parent == out and Path(tls[key]).is_file(), (key, tls[key])
    client = build_config(ZenohConfig(config_file=str(out / "client-mtls.json5")))
    assert Path(json.loads(client.get_json("transport/link/tls/root_ca_certificate"))) == out / "ca.pem"
    # the copies count as files a second run would overwrite
    assert cli.main(["certs", "--out", str(out), "--templates"]) == 1
    assert "refusing to overwrite" in capsys.readouterr().err
