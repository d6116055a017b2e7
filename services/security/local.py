"""Every secret a mimic deployment needs, made in one directory, and the identity each process gets from it.

    secrets = LocalSecrets.create(Path("data/secrets"))     # or .load(...) for a directory made earlier
    secrets.auth("plant")                                     # BusAuth: the plant's username and password
    secrets.child_env("trainer")                              # the environment a launcher gives the trainer
    secrets.trainer_token                                     # what REST clients send as bearer token

``mimic secrets --out DIR [--tls]`` writes the same files for a deployment (docker-compose.yml mounts them as
secrets). The directory holds, readable by its owner only:

* ``users.txt``: the router's user/password dictionary; ``<role>.credentials``: each role's ``user:password``;
* ``acl.json5``: the access-control policy of services/security/roles.py;
* ``model-signing.key`` (the trainer's Ed25519 key), ``model-verify.pub`` (what policies trust);
* ``trainer.token``: the bearer token of the trainer's REST API;
* with TLS, ``tls/``: a CA, the router's certificate (for the given host names) and one client certificate per
  role (common name = role), for TLS and mutual TLS.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import ipaddress
import os
import secrets as random_tokens
import tempfile
from dataclasses import dataclass
from pathlib import Path

from services.security.auth import CREDENTIALS_ENV, BusAuth, read_credentials
from services.security.roles import ROLES, render_acl
from services.security.signing import ModelSigner, generate_key_pair

#: where ``mimic up`` keeps a data directory's secrets
SECRETS_SUBDIR = "secrets"
#: the processes whose role is their own name; every other client runs as ``experiment``
SERVICE_ROLES = frozenset(ROLES)
#: names the router's certificate is valid for: the compose service name and loopback
DEFAULT_ROUTER_HOSTS = ("router", "localhost", "127.0.0.1")
SIGNING_KEY_ENV = "MIMIC_MODEL_SIGNING_KEY_FILE"
VERIFY_KEY_ENV = "MIMIC_MODEL_VERIFY_KEY_FILE"
TOKEN_ENV = "MIMIC_TRAINER_TOKEN_FILE"
INSECURE_MODELS_ENV = "MIMIC_INSECURE_UNSIGNED_MODELS"


def _write_private(path: Path, data: bytes | str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    with os.fdopen(os.open(path, flags, 0o600), "wb") as handle:
        handle.write(data.encode() if isinstance(data, str) else data)


@dataclass(frozen=True)
class LocalSecrets:
    """A directory of secrets (see the module docstring)."""

    directory: Path
    #: with TLS files: the router asks every client for its certificate (mutual TLS)
    mtls: bool = False

    @classmethod
    def create(cls, directory: Path, tls: bool = False, router_hosts: tuple[str, ...] = DEFAULT_ROUTER_HOSTS,
               mtls: bool = False) -> LocalSecrets:
        """Make every secret anew in ``directory`` (created owner-only); ``tls``: certificates too."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True, mode=0o700)
        passwords = {role: random_tokens.token_urlsafe(24) for role in ROLES}
        _write_private(directory / "users.txt", "".join(f"{role}:{pw}\n" for role, pw in passwords.items()))
        for role, password in passwords.items():
            _write_private(directory / f"{role}.credentials", f"{role}:{password}\n")
        _write_private(directory / "acl.json5", render_acl())
        private_pem, public_pem = generate_key_pair()
        _write_private(directory / "model-signing.key", private_pem)
        _write_private(directory / "model-verify.pub", public_pem)
        _write_private(directory / "trainer.token", random_tokens.token_urlsafe(32) + "\n")
        if tls:
            write_certificates(directory / "tls", router_hosts)
        return cls(directory, mtls)

    @classmethod
    def load(cls, directory: Path) -> LocalSecrets:
        """Secrets made earlier; ``FileNotFoundError`` naming the first missing file."""
        found = cls(Path(directory))
        for path in (found.directory / "users.txt", found.directory / "acl.json5", found.directory / "trainer.token",
                     found.directory / "model-signing.key", found.directory / "model-verify.pub",
                     *(found.directory / f"{role}.credentials" for role in ROLES)):
            if not path.is_file():
                raise FileNotFoundError(f"missing secret {path} (make them with `mimic secrets --out DIR`)")
        return found

    @classmethod
    def load_or_create(cls, directory: Path) -> LocalSecrets:
        """The secrets in ``directory``, made there first if it has none (``mimic up``, ``mimic record``)."""
        return cls.load(directory) if secrets_made(directory) else cls.create(directory)

    @classmethod
    def load_if_made(cls, directory: Path) -> LocalSecrets | None:
        """The secrets in ``directory``, None if it has none (services on an open bus)."""
        return cls.load(directory) if secrets_made(directory) else None

    @property
    def tls(self) -> bool:
        return (self.directory / "tls" / "ca.pem").is_file()

    @property
    def trainer_token(self) -> str:
        return (self.directory / "trainer.token").read_text().strip()

    def signer(self) -> ModelSigner:
        """The trainer's model signer."""
        return ModelSigner.from_file(self.directory / "model-signing.key")

    def auth(self, role: str) -> BusAuth:
        """The bus identity of a client of ``role`` (with this directory's TLS files, if it has them; with
        ``mtls``, its client certificate too)."""
        if role not in ROLES:
            raise ValueError(f"unknown role {role!r}: expected one of {sorted(ROLES)}")
        user, password = read_credentials(self.directory / f"{role}.credentials")
        return BusAuth(user=user, password=password, **self._tls_files(role, self.mtls))

    def router_auth(self) -> BusAuth:
        """A router's identity: the dictionary and policy it enforces, and the ``router`` role's credentials it
        logs in with when it links to another router."""
        user, password = read_credentials(self.directory / "router.credentials")
        return BusAuth(user=user, password=password, users_file=self.directory / "users.txt",
                       acl_file=self.directory / "acl.json5", **self._tls_files("router", self.mtls))

    def _tls_files(self, name: str, mtls: bool) -> dict:
        if not self.tls:
            return {}
        folder = self.directory / "tls"
        files = {"root_ca": folder / "ca.pem", "mtls": mtls}
        if name == "router" or mtls:
            files |= {"certificate": folder / f"{name}.pem", "private_key": folder / f"{name}.key"}
        return files

    def child_env(self, service: str) -> dict[str, str]:
        """The environment of ``python -m services.<service>``: its own credentials and nothing of anyone else's
        (the router: the dictionary and the ACL; the trainer: the signing key and token; a policy: the verify key)."""
        role = service if service in SERVICE_ROLES else "experiment"
        if service == "router":
            env = dataclasses.replace(self.router_auth(), user=None, password=None).env()
        else:
            env = BusAuth(**self._tls_files(role, self.mtls)).env()
        env[CREDENTIALS_ENV] = str(self.directory / f"{role}.credentials")  # the password stays in its file
        env |= {SIGNING_KEY_ENV: "", VERIFY_KEY_ENV: "", TOKEN_ENV: "", INSECURE_MODELS_ENV: "0"}
        if service == "trainer":
            env |= {SIGNING_KEY_ENV: str(self.directory / "model-signing.key"),
                    TOKEN_ENV: str(self.directory / "trainer.token")}
        if service == "policy":
            env[VERIFY_KEY_ENV] = str(self.directory / "model-verify.pub")
        return env


def secrets_made(directory: Path) -> bool:
    """Whether ``directory`` holds secrets (its user dictionary is the first file ``create`` writes)."""
    return (Path(directory) / "users.txt").is_file()


def throwaway_secrets(stack: contextlib.ExitStack) -> LocalSecrets:
    """Fresh secrets for one run, in a temporary directory removed when ``stack`` closes."""
    return LocalSecrets.create(Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mimic-secrets-"))))


def write_certificates(folder: Path, router_hosts: tuple[str, ...] = DEFAULT_ROUTER_HOSTS, days: int = 365) -> None:
    """A CA (``ca.pem``; its key ``ca.key``), the router's certificate for ``router_hosts`` and one client
    certificate per role, all ECDSA P-256 and valid for ``days``."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    now = datetime.datetime.now(datetime.UTC)

    def name(common: str) -> x509.Name:
        return x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "mimic"),
                          x509.NameAttribute(NameOID.COMMON_NAME, common)])

    def save(stem: str, key, certificate) -> None:
        _write_private(folder / f"{stem}.key", key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
        _write_private(folder / f"{stem}.pem", certificate.public_bytes(serialization.Encoding.PEM))

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca = (x509.CertificateBuilder().subject_name(name("mimic CA")).issuer_name(name("mimic CA"))
          .public_key(ca_key.public_key()).serial_number(x509.random_serial_number())
          .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .sign(ca_key, hashes.SHA256()))
    save("ca", ca_key, ca)

    def alt_name(host: str) -> x509.GeneralName:
        try:
            return x509.IPAddress(ipaddress.ip_address(host))
        except ValueError:
            return x509.DNSName(host)

    for stem in ROLES:  # the router's own among them
        key = ec.generate_private_key(ec.SECP256R1())
        # the router's certificate also serves its own client sessions (a healthcheck, a link to another router)
        usage = [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH] if stem == "router" else \
            [ExtendedKeyUsageOID.CLIENT_AUTH]
        builder = (x509.CertificateBuilder().subject_name(name(stem)).issuer_name(ca.subject)
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5))
                   .not_valid_after(now + datetime.timedelta(days=days))
                   .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                   .add_extension(x509.ExtendedKeyUsage(usage), critical=False))
        if stem == "router":
            builder = builder.add_extension(x509.SubjectAlternativeName([alt_name(h) for h in router_hosts]),
                                            critical=False)
        else:
            builder = builder.add_extension(x509.SubjectAlternativeName([x509.DNSName(stem)]), critical=False)
        save(stem, key, builder.sign(ca_key, hashes.SHA256()))
