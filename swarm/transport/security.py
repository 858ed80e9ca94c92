"""The secure profile (issue 16): mutual TLS for every node and a router ACL per identity.

Why: on a shared network anyone who reaches the router could join a run, publish a state or
an ``rk`` that every robot obeys, or claim a robot's slot. The runtime already drops a message
whose ``sender`` does not own its key (docs/protocol.md), but that field is only a claim.
Under this profile the claim is checked by the router: each node proves who it is with a
certificate from the run's CA (its common name is its identity: ``world``, ``coordinator``,
``recorder``, ``router``, ``agent-<i>``), and the router's ``access_control`` lets each
identity publish, subscribe, query and answer only on the keys its role needs, default deny.

This module has no Zenoh session logic of its own: it makes and checks certificates
(:func:`make_certificates`, :func:`check_certificates`) and builds the two pieces of Zenoh
configuration (:func:`tls_config`, :func:`router_acl`) that the CLI adds to
``swarm.transport.session.zenoh_config``. The threat model, the ACL table and key rotation are in
docs/security.md.

Files in a certificate directory (the same layout whether made here or by an organisation's
PKI): ``ca.pem`` (the trust root every node checks its peers against), ``ca-key.pem`` (only
where certificates are made; never copied to a node), and per node ``<cn>.pem`` (its
certificate) and ``<cn>-key.pem`` (its private key, mode 0600).
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import re
import stat
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

from cryptography import x509
from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec, ed448, ed25519
from cryptography.hazmat.primitives.asymmetric.types import CertificateIssuerPrivateKeyTypes
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from swarm.wire.keys import Keys

CA_CERT = "ca.pem"
CA_KEY = "ca-key.pem"
DEFAULT_DAYS = 90  # node certificates: short enough that rotation is routine
DEFAULT_CA_DAYS = 3650
# Always in a certificate's subject alternative names, so that a node on the router's host can
# connect to tls/127.0.0.1:PORT or tls/localhost:PORT with Zenoh's hostname check on.
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
# A node's certificate may not start later than this after "now": a clock a little behind the
# CA's host must not make fresh certificates unusable.
_BACKDATE = dt.timedelta(minutes=5)
_FIXED_MEMBERS = ("world", "coordinator", "recorder", "router")
_AGENT_CN = re.compile(r"agent-(0|[1-9][0-9]*)")


class CertificateError(ValueError):
    """A certificate or key that a node cannot use; ``str()`` is one line naming the file
    and the reason, so the CLI can print it and exit 2 before Zenoh ever tries to connect."""


# -- identities ------------------------------------------------------------------------------


def common_name(member: str) -> str:
    """The certificate common name of a run member: ``agent/3`` (the runtime's member name,
    which has a slash) is ``agent-3``; ``world``, ``coordinator``, ``recorder``, ``router`` are
    themselves. A common name is also accepted unchanged."""
    if member.startswith("agent/"):
        member = "agent-" + member[len("agent/") :]
    if member in _FIXED_MEMBERS or _AGENT_CN.fullmatch(member):
        return member
    raise ValueError(
        f"unknown member {member!r}: expected world, coordinator, recorder, router or agent/<i>"
    )


def robot_of_common_name(name: str) -> int | None:
    """The robot index an ``agent-<i>`` certificate stands for, None for any other node.

    Under the secure profile an agent's slot comes from here, not from ``--id``: the ACL only
    lets ``agent-i`` publish under ``agent/<i>/``, so any other slot could never work."""
    match = _AGENT_CN.fullmatch(name)
    return int(match.group(1)) if match else None


def members(robots: int) -> tuple[str, ...]:
    """Every common name a run of ``robots`` robots needs a certificate for."""
    if robots < 0:
        raise ValueError(f"robots must be >= 0, got {robots}")
    return (*_FIXED_MEMBERS, *(f"agent-{i}" for i in range(robots)))


@dataclass(frozen=True)
class NodeFiles:
    """The three files one node reads: its certificate, its key and the CA to trust."""

    common_name: str
    certificate: Path
    private_key: Path
    root_ca: Path


def node_files(directory: str | os.PathLike[str], member: str) -> NodeFiles:
    """Where ``member``'s files are in ``directory`` (nothing is read)."""
    base = Path(directory)
    name = common_name(member)
    return NodeFiles(name, base / f"{name}.pem", base / f"{name}-key.pem", base / CA_CERT)


# -- making certificates ---------------------------------------------------------------------


@dataclass(frozen=True)
class CertificateAuthority:
    """An existing CA to sign node certificates with, e.g. an organisation's intermediate CA.

    Its key is read, never copied: only its certificate goes into the directory as ``ca.pem``.
    """

    certificate: Path
    private_key: Path


@dataclass(frozen=True)
class CertificateSet:
    """What :func:`make_certificates` wrote."""

    directory: Path
    ca: Path
    common_names: tuple[str, ...]
    not_after: dt.datetime  # of the node certificates, UTC


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _write_private(path: Path, data: bytes) -> None:
    """Write a secret with mode 0600 from the start (never world-readable, not even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.fchmod(fd, 0o600)  # an existing file keeps its old mode through O_CREAT
        os.write(fd, data)
    finally:
        os.close(fd)


def _write_public(path: Path, data: bytes) -> None:
    path.write_bytes(data)
    path.chmod(0o644)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    # PKCS#8, unencrypted: the one private key format every rustls key loader Zenoh uses reads.
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _subject_names(names: Iterable[str]) -> list[x509.GeneralName]:
    """DNS names and IP addresses, in order, without duplicates."""
    out: list[x509.GeneralName] = []
    seen: set[str] = set()
    for name in names:
        if not name or name in seen:
            continue
        seen.add(name)
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(name)))
        except ValueError:
            out.append(x509.DNSName(name))
    return out


def _new_ca(days: int) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "swarm-formation development CA")])
    now = _now()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def issue_certificate(
    ca_cert: x509.Certificate,
    ca_key: CertificateIssuerPrivateKeyTypes,
    name: str,
    *,
    not_before: dt.datetime,
    not_after: dt.datetime,
    extra_names: Sequence[str] = (),
) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """One node's key and certificate, signed by the CA.

    The common name is the node's identity for the router's ACL. The certificate is good for
    both ends of a TLS link (server and client auth) because a node may listen as well as
    connect; its alternative names are the loopback names, the common name itself (a
    container named after its node) and ``extra_names`` (DNS names or IPs the router is
    reached by), since rustls checks the host against those names only, never the CN.
    """
    key = ec.generate_private_key(ec.SECP256R1())
    # Ed25519/Ed448 CA keys sign without a separate hash; EC and RSA use SHA-256.
    algorithm = (
        None
        if isinstance(ca_key, ed25519.Ed25519PrivateKey | ed448.Ed448PrivateKey)
        else hashes.SHA256()
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(not_before)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(
            x509.SubjectAlternativeName(_subject_names([*LOOPBACK_NAMES, name, *extra_names])),
            critical=False,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_cert.public_key()),  # type: ignore[arg-type]
            critical=False,
        )
        .sign(ca_key, algorithm)
    )
    return cert, key


def _load_ca(ca: CertificateAuthority) -> tuple[x509.Certificate, CertificateIssuerPrivateKeyTypes]:
    cert = _read_certificate(Path(ca.certificate))
    try:
        key = serialization.load_pem_private_key(Path(ca.private_key).read_bytes(), password=None)
    except FileNotFoundError:
        raise CertificateError(f"{ca.private_key}: no such file") from None
    except (ValueError, TypeError) as exc:
        raise CertificateError(
            f"{ca.private_key}: not an unencrypted PEM private key ({exc})"
        ) from None
    if cert.public_key() != key.public_key():
        raise CertificateError(
            f"{ca.private_key}: does not match the CA certificate {ca.certificate}"
        )
    return cert, key  # type: ignore[return-value]


def make_certificates(
    directory: str | os.PathLike[str],
    robots: int,
    *,
    days: int = DEFAULT_DAYS,
    ca: CertificateAuthority | None = None,
    extra_names: Sequence[str] = (),
    new_ca: bool = False,
    names: Sequence[str] | None = None,
) -> CertificateSet:
    """Write a key and certificate for every node of a run of ``robots`` robots.

    The CA, in order of preference: ``ca`` (an organisation's CA: its certificate is copied to
    ``ca.pem``, its key stays where it is); else the ``ca.pem``/``ca-key.pem`` already in
    ``directory`` (so running this again rotates every node key under the same trust root,
    and nodes on other hosts keep trusting the router); else, or with ``new_ca``, a new
    development CA (ECDSA P-256, ten years). Node certificates last ``days``.

    ``extra_names``: DNS names or IP addresses the router (or a listening node) is reached by
    besides loopback, e.g. a container service name ``router`` or a LAN address; they go into
    every certificate, since a node may be moved. ``names``: only these common names (a
    subset of :func:`members`), e.g. to re-issue one agent's certificate.
    """
    base = Path(directory)
    base.mkdir(parents=True, exist_ok=True)
    if days <= 0:
        raise ValueError(f"days must be > 0, got {days}")
    wanted = members(robots) if names is None else tuple(common_name(n) for n in names)
    if ca is not None:
        ca_cert, ca_key = _load_ca(ca)
        if Path(ca.certificate).resolve() != (base / CA_CERT).resolve():
            _write_public(base / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM))
    elif not new_ca and (base / CA_CERT).exists() and (base / CA_KEY).exists():
        ca_cert, ca_key = _load_ca(CertificateAuthority(base / CA_CERT, base / CA_KEY))
    else:
        ca_cert, new_key = _new_ca(DEFAULT_CA_DAYS)
        ca_key = new_key
        _write_private(base / CA_KEY, _pem_key(new_key))
        _write_public(base / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM))
    now = _now()
    not_after = min(now + dt.timedelta(days=days), ca_cert.not_valid_after_utc)
    for name in wanted:
        cert, key = issue_certificate(
            ca_cert,
            ca_key,
            name,
            not_before=now - _BACKDATE,
            not_after=not_after,
            extra_names=extra_names,
        )
        files = node_files(base, name)
        # The key first: a reader never pairs a new certificate with the old key.
        _write_private(files.private_key, _pem_key(key))
        _write_public(files.certificate, cert.public_bytes(serialization.Encoding.PEM))
    return CertificateSet(base, base / CA_CERT, wanted, not_after)


# -- checking certificates -------------------------------------------------------------------


@dataclass(frozen=True)
class CheckedCertificate:
    """A node's files that passed :func:`check_certificates`."""

    files: NodeFiles
    not_after: dt.datetime  # UTC
    robot: int | None  # the robot an agent-<i> certificate stands for


def _read_certificate(path: Path) -> x509.Certificate:
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CertificateError(f"{path}: no such file") from None
    except OSError as exc:
        raise CertificateError(f"{path}: cannot read it ({exc.strerror})") from None
    try:
        return x509.load_pem_x509_certificate(data)
    except ValueError:
        raise CertificateError(f"{path}: not a PEM certificate") from None


def _check_window(path: Path, cert: x509.Certificate, now: dt.datetime) -> None:
    if now < cert.not_valid_before_utc:
        raise CertificateError(
            f"{path}: not valid yet (from {cert.not_valid_before_utc:%Y-%m-%d %H:%M:%SZ}; "
            "is this host's clock right?)"
        )
    if now > cert.not_valid_after_utc:
        raise CertificateError(f"{path}: expired on {cert.not_valid_after_utc:%Y-%m-%d %H:%M:%SZ}")


def check_certificates(
    directory: str | os.PathLike[str],
    member: str,
    *,
    now: dt.datetime | None = None,
    strict_permissions: bool = True,
) -> CheckedCertificate:
    """Check ``member``'s files before Zenoh uses them, so a bad one is a one-line error.

    Zenoh itself reports a bad certificate only as a failed connection after its connect
    timeout, with the cause deep in its log; this names the file and the reason at once:
    missing or unreadable, not PEM, expired or not yet valid (own or CA's), not signed by
    ``ca.pem``, a common name that is not the member's, or a key that does not match the
    certificate or that others can read (``strict_permissions``). Raises
    :class:`CertificateError`; reads only local files, so it never hangs.
    """
    files = node_files(directory, member)
    now = now or _now()
    ca = _read_certificate(files.root_ca)
    _check_window(files.root_ca, ca, now)
    try:
        if not ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca:
            raise CertificateError(f"{files.root_ca}: not a CA certificate")
    except x509.ExtensionNotFound:
        raise CertificateError(
            f"{files.root_ca}: not a CA certificate (no basic constraints)"
        ) from None
    cert = _read_certificate(files.certificate)
    try:
        cert.verify_directly_issued_by(ca)
    except (ValueError, TypeError, InvalidSignature):
        raise CertificateError(
            f"{files.certificate}: not signed by the CA in {files.root_ca} "
            f"(issuer {cert.issuer.rfc4514_string()!r})"
        ) from None
    _check_window(files.certificate, cert, now)
    names = [a.value for a in cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)]
    if names != [files.common_name]:
        raise CertificateError(
            f"{files.certificate}: common name {', '.join(map(str, names)) or '(none)'} "
            f"is not {files.common_name}"
        )
    try:
        mode = files.private_key.stat().st_mode
        data = files.private_key.read_bytes()
    except FileNotFoundError:
        raise CertificateError(f"{files.private_key}: no such file") from None
    except OSError as exc:
        raise CertificateError(f"{files.private_key}: cannot read it ({exc.strerror})") from None
    if strict_permissions and mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise CertificateError(
            f"{files.private_key}: readable by others (mode {stat.S_IMODE(mode):04o}); chmod 600 it"
        )
    try:
        key = serialization.load_pem_private_key(data, password=None)
    except (ValueError, TypeError):
        raise CertificateError(f"{files.private_key}: not an unencrypted PEM private key") from None
    if key.public_key() != cert.public_key():
        raise CertificateError(f"{files.private_key}: does not match {files.certificate}")
    return CheckedCertificate(
        files, cert.not_valid_after_utc, robot_of_common_name(files.common_name)
    )


# -- Zenoh configuration: TLS ----------------------------------------------------------------


class _Insertable(Protocol):
    def insert_json5(self, key: str, value: str) -> Any: ...

    def get_json(self, key: str) -> str: ...


C = TypeVar("C", _Insertable, dict[str, Any])


def tls_endpoint(endpoint: str) -> str:
    """``tcp/HOST:PORT`` (or any ``PROTO/HOST:PORT``) as ``tls/HOST:PORT``.

    Zenoh's TLS link runs over TCP on the same ports; any ``#`` or ``?`` suffix is kept."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or not rest:
        raise ValueError(f"endpoint {endpoint!r}: expected PROTOCOL/ADDRESS, e.g. tcp/HOST:7447")
    if proto not in ("tcp", "tls"):
        raise ValueError(f"endpoint {endpoint!r}: the secure profile runs over tcp/tls only")
    return f"tls/{rest}"


def tls_inserts(
    directory: str | os.PathLike[str],
    member: str,
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
) -> dict[str, Any]:
    """The Zenoh config entries (json5 key path -> JSON value) that put ``member`` on mTLS.

    - ``transport/link/tls/root_ca_certificate``: ``ca.pem``; each side checks the other's
      certificate against it, so a certificate of another CA is refused during the handshake.
    - ``.../listen_certificate``/``listen_private_key`` and ``connect_certificate``/
      ``connect_private_key``: the node's own pair on both sides (the router listens, other
      nodes connect, and any node may do both).
    - ``.../enable_mtls``: ``true`` on both sides. On the listener it demands a client
      certificate; on a client it is what makes Zenoh *send* one (checked with zenoh-python
      1.10: without it a client presents no certificate, the router has no common name for
      the ACL, and mTLS fails).
    - ``.../verify_name_on_connect``: ``true``, the router's certificate must name the host
      in the endpoint (see ``extra_names`` of :func:`make_certificates`).
    - ``.../close_link_on_expiration``: ``true``, a link ends when a certificate on it
      expires, so a rotated-out key does not live on in an open session.
    - ``transport/link/protocols``: ``["tls"]``, so neither side accepts or opens plain TCP.
    - ``connect/endpoints``/``listen/endpoints``: the given endpoints as ``tls/HOST:PORT``.

    The files are not read here: call :func:`check_certificates` first for a clear error.
    """
    files = node_files(directory, member)
    tls = "transport/link/tls"
    inserts: dict[str, Any] = {
        f"{tls}/root_ca_certificate": str(files.root_ca),
        f"{tls}/listen_certificate": str(files.certificate),
        f"{tls}/listen_private_key": str(files.private_key),
        f"{tls}/connect_certificate": str(files.certificate),
        f"{tls}/connect_private_key": str(files.private_key),
        f"{tls}/enable_mtls": True,
        f"{tls}/verify_name_on_connect": True,
        f"{tls}/close_link_on_expiration": True,
        "transport/link/protocols": ["tls"],
    }
    if connect:
        inserts["connect/endpoints"] = [tls_endpoint(e) for e in connect]
    if listen:
        inserts["listen/endpoints"] = [tls_endpoint(e) for e in listen]
    return inserts


def _endpoints(config: _Insertable | Mapping[str, Any], key: str) -> list[str]:
    if isinstance(config, Mapping):
        value = config.get(key, [])
        return list(json.loads(value) if isinstance(value, str) else value)
    try:
        value = json.loads(config.get_json(key))
    except Exception:  # zenoh.ZError for a key that is not set; nothing to convert then
        return []
    # A default zenoh.Config holds per-mode defaults ({"router": [...], "peer": [...]}):
    # left as they are (transport/link/protocols keeps them off anyway).
    return list(value) if isinstance(value, list) else []


def tls_config(
    config: C,
    directory: str | os.PathLike[str],
    member: str,
    *,
    check: bool = True,
) -> C:
    """Put ``config`` (a ``zenoh.Config``, or a dict of json5 key -> value inserts) on mTLS.

    Its connect and listen endpoints are rewritten from ``tcp/`` to ``tls/``, and the entries
    of :func:`tls_inserts` added. With ``check`` (the default) :func:`check_certificates`
    runs first, so a bad file raises :class:`CertificateError` here rather than a timeout in
    ``zenoh.open``. A ``zenoh.Config`` is changed in place; a dict is copied. Returns it.
    """
    if check:
        check_certificates(directory, member)
    inserts = tls_inserts(
        directory,
        member,
        connect=_endpoints(config, "connect/endpoints"),
        listen=_endpoints(config, "listen/endpoints"),
    )
    if isinstance(config, dict):
        return {**config, **inserts}  # type: ignore[return-value]
    for key, value in inserts.items():
        config.insert_json5(key, json.dumps(value))
    return config


# -- Zenoh configuration: the router's ACL ---------------------------------------------------

# What each role does on a key, as the (flow, message) pairs the router must allow. Zenoh's
# ACL checks every message twice: on ingress, as sent by the node it came from, and on egress,
# as about to be sent to the node it goes to, each against that node's own rules.
_ROLE_MESSAGES: dict[str, tuple[tuple[str, tuple[str, ...]], ...]] = {
    # put from the node.
    "publish": (("ingress", ("put",)),),
    # declare a subscriber; the router forwards matching puts to it.
    "subscribe": (("ingress", ("declare_subscriber",)), ("egress", ("put",))),
    # send a query; receive the replies.
    "query": (("ingress", ("query",)), ("egress", ("reply",))),
    # declare a queryable; receive the queries; send the replies.
    "serve": (("ingress", ("declare_queryable", "reply")), ("egress", ("query",))),
    # declare its own liveliness token.
    "token": (("ingress", ("liveliness_token",)),),
    # watch tokens (a liveliness subscriber with history, or a liveliness query); receive them.
    "watch": (
        ("ingress", ("declare_liveliness_subscriber", "liveliness_query")),
        ("egress", ("liveliness_token",)),
    ),
    # learn which subscribers and queryables exist. A client only sends a put (or a query)
    # if the router has told it of a matching subscriber (queryable): measured with
    # zenoh-python 1.10, agent-3 allowed to put on agent/3/** but not to hear of the world's
    # subscriber on agent/*/command (not included in agent/3/**) had every put dropped at
    # the source. The declarations carry key expressions only, never data.
    "discover": (("egress", ("declare_subscriber", "declare_queryable")),),
}


@dataclass(frozen=True)
class Grant:
    """One line of the ACL table: ``subject`` may ``role`` on ``key_exprs``."""

    subject: str  # a certificate common name
    role: str  # a key of _ROLE_MESSAGES
    key_exprs: tuple[str, ...]


def grants(run_id: str, robots: int) -> tuple[Grant, ...]:
    """The ACL table of docs/security.md: every key each node uses (docs/protocol.md), and no
    other. Zenoh allows a message if some allowed key expression *includes* its key, so a
    subscriber on ``agent/*/command`` needs exactly that (or a wider) expression here."""
    k = Keys(run_id)
    p = k.prefix
    config_query = (k.config(),)
    table = [
        Grant("world", "publish", (f"{p}/world/**",)),
        Grant("world", "subscribe", (f"{p}/agent/*/command", k.tally("recorder"), k.rk())),
        Grant("world", "serve", (k.config(), k.slots())),
        Grant("world", "token", (k.alive("world"),)),
        Grant("coordinator", "publish", (f"{p}/coordinator/**",)),
        Grant("coordinator", "subscribe", (f"{p}/agent/*/repulsion", k.end(), k.state())),
        Grant("coordinator", "query", config_query),
        Grant("coordinator", "token", (k.alive("coordinator"),)),
        Grant("recorder", "publish", (f"{p}/recorder/**",)),
        Grant("recorder", "subscribe", (k.all(),)),
        Grant("recorder", "query", config_query),
        Grant("recorder", "token", (k.alive("recorder"),)),
    ]
    for i in range(robots):
        cn = f"agent-{i}"
        table += [
            Grant(cn, "publish", (f"{p}/agent/{i}/**",)),
            Grant(cn, "subscribe", (k.state(), k.sensing(i), k.rk(), k.end())),
            Grant(cn, "query", (k.config(), k.slots())),
            Grant(cn, "token", (k.alive(f"agent/{i}"),)),
        ]
    subjects = ["world", "coordinator", "recorder", *(f"agent-{i}" for i in range(robots))]
    for s in subjects:
        table.append(Grant(s, "watch", (k.alive_all(),)))  # the start barrier
        table.append(Grant(s, "discover", (k.all(),)))
    return tuple(table)


def router_acl(run_id: str, robots: int) -> dict[str, Any]:
    """The router's ``access_control`` config (insert it with
    ``config.insert_json5("access_control", json.dumps(router_acl(...)))``).

    Default deny; one subject per certificate common name (``cert_common_names``), so a
    client whose link has no certificate, or a name not listed, matches no subject and may do
    nothing. The router's own session is not a transport and is not filtered. Denials are
    logged by Zenoh at TRACE level (target ``zenoh::net::routing::interceptor::access_control``,
    docs/security.md); a client matching no subject is logged at INFO.
    """
    table = grants(run_id, robots)
    rules: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    names = sorted({g.subject for g in table})
    for n, grant in enumerate(table):
        ids = []
        for m, (flow, messages) in enumerate(_ROLE_MESSAGES[grant.role]):
            rule_id = f"r{n}-{m}-{grant.subject}-{grant.role}-{flow}"
            ids.append(rule_id)
            rules.append(
                {
                    "id": rule_id,
                    "permission": "allow",
                    "flows": [flow],
                    "messages": list(messages),
                    "key_exprs": list(grant.key_exprs),
                }
            )
        policies.append({"rules": ids, "subjects": [f"cn-{grant.subject}"]})
    subjects = [{"id": f"cn-{name}", "cert_common_names": [name]} for name in names]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# Zenoh's ACL decisions are TRACE events of this target; with this filter a router logs them
# and little else (pass to zenoh.init_log_from_env_or, or set RUST_LOG).
ACL_LOG_FILTER = "warn,zenoh::net::routing::interceptor::access_control=trace"
