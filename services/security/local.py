"""Every secret a mimic deployment needs, made in one directory, and the identity each process gets from it.

    secrets = LocalSecrets.create(Path("data/secrets"), robots=["hex1", "hex2"])   # or .load(...) made earlier
    secrets.auth("plant", "hex1")                             # BusAuth: hex1's plant's username and password
    secrets.child_env("trainer")                              # the environment a launcher gives the trainer
    secrets.trainer_token                                     # what REST clients send as bearer token

``mimic secrets --out DIR [--tls] [--robots hex1,hex2,hex3]`` writes the same files for a deployment
(docker-compose.yml mounts them as secrets). The directory holds, readable by its owner only (every file 0600,
every folder 0700, whatever was there before; services refuse a secret readable by anyone else,
services/security/auth.py):

* ``users.txt``: the router's user/password dictionary; ``<login>.credentials``: each login's ``user:password``,
  one per role and, for the plant and teleop roles, one per robot (``plant-hex1.credentials``: services/security/
  roles.py ``identity``);
* ``acl.json5``: the access-control policy of services/security/roles.py for the directory's robots;
* ``model-signing.key`` (the trainer's Ed25519 key), ``model-verify.pub`` (what policies trust);
* ``trainer.token``: the bearer token of the trainer's REST API;
* with TLS, ``tls/``: a CA, the router's certificate (for the given host names) and one client certificate per
  login (common name = login), for TLS and mutual TLS.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import ipaddress
import os
import secrets as random_tokens
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from services.security.auth import CREDENTIALS_ENV, BusAuth, read_credentials, require_private
from services.security.roles import DEFAULT_ROBOTS, ROLES, identities, identity, render_acl, robots_of
from services.security.signing import ModelSigner, generate_key_pair

#: where ``mimic up`` keeps a data directory's secrets
SECRETS_SUBDIR = "secrets"
#: the processes whose role is their own name, or another role's (the Foxglove bridge only watches: ``view``);
#: every other client runs as ``experiment``
SERVICE_ROLES = {name: name for name in ROLES} | {"foxglove_bridge": "view"}
#: names the router's certificate is valid for: the compose service name and loopback
DEFAULT_ROUTER_HOSTS = ("router", "localhost", "127.0.0.1")
SIGNING_KEY_ENV = "MIMIC_MODEL_SIGNING_KEY_FILE"
VERIFY_KEY_ENV = "MIMIC_MODEL_VERIFY_KEY_FILE"
TOKEN_ENV = "MIMIC_TRAINER_TOKEN_FILE"
INSECURE_MODELS_ENV = "MIMIC_INSECURE_UNSIGNED_MODELS"
#: the files every secrets directory holds besides the logins' credentials
_COMMON_FILES = ("users.txt", "acl.json5", "trainer.token", "model-signing.key", "model-verify.pub")


def _private_folder(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(folder, 0o700)  # mkdir leaves an existing folder's mode as it was


def _write_private(path: Path, data: bytes | str) -> None:
    _private_folder(path.parent)
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC
    with os.fdopen(os.open(path, flags, 0o600), "wb") as handle:
        os.fchmod(handle.fileno(), 0o600)  # open's mode applies to a new file only: a rotation rewrites old ones
        handle.write(data.encode() if isinstance(data, str) else data)


def _paths(directory: Path) -> list[Path]:
    """The directory and everything under it (symbolic links left out: never followed)."""
    return [directory, *(path for path in sorted(directory.rglob("*")) if not path.is_symlink())]


def _make_private(directory: Path) -> None:
    """Every folder 0700 and every file 0600 under ``directory``, the files of earlier rotations included."""
    for path in _paths(directory):
        os.chmod(path, 0o700 if path.is_dir() else 0o600)


def parse_owner(text: str) -> tuple[int, int]:
    """``UID[:GID]`` (numbers; the group defaults to the uid) as ``(uid, gid)``; ``ValueError`` otherwise."""
    uid, _, gid = text.partition(":")
    if not uid.isdigit() or not (gid.isdigit() or gid == ""):
        raise ValueError(f"owner {text!r} is not UID[:GID] (numbers, e.g. 1000 or 1000:1000)")
    return int(uid), int(gid or uid)


@dataclass(frozen=True)
class LocalSecrets:
    """A directory of secrets (see the module docstring)."""

    directory: Path
    #: with TLS files: the router asks every client for its certificate (mutual TLS)
    mtls: bool = False

    @classmethod
    def create(cls, directory: Path, tls: bool = False, router_hosts: tuple[str, ...] = DEFAULT_ROUTER_HOSTS,
               mtls: bool = False, robots: Iterable[str] = DEFAULT_ROBOTS) -> LocalSecrets:
        """Make every secret anew in ``directory`` for ``robots`` (owner-only, whatever was there before: the
        credentials of logins no longer made are removed); ``tls``: certificates too."""
        directory = Path(directory)
        robots = list(dict.fromkeys(robots))
        if not robots:
            raise ValueError("name at least one robot to make the plant's and teleop's logins for")
        _private_folder(directory)
        logins = identities(robots)
        passwords = {login: random_tokens.token_urlsafe(24) for login in logins}
        for stale in directory.glob("*.credentials"):
            if stale.stem not in passwords:
                stale.unlink()
        _write_private(directory / "users.txt", "".join(f"{login}:{pw}\n" for login, pw in passwords.items()))
        for login, password in passwords.items():
            _write_private(directory / f"{login}.credentials", f"{login}:{password}\n")
        _write_private(directory / "acl.json5", render_acl(robots))
        private_pem, public_pem = generate_key_pair()
        _write_private(directory / "model-signing.key", private_pem)
        _write_private(directory / "model-verify.pub", public_pem)
        _write_private(directory / "trainer.token", random_tokens.token_urlsafe(32) + "\n")
        if tls:
            write_certificates(directory / "tls", router_hosts, logins)
        _make_private(directory)
        return cls(directory, mtls)

    @classmethod
    def load(cls, directory: Path) -> LocalSecrets:
        """Secrets made earlier; ``FileNotFoundError`` naming the first missing file, ``ValueError`` (the fix in
        the text) when one is readable by anyone but its owner."""
        found = cls(Path(directory))
        for path in (*(found.directory / name for name in _COMMON_FILES),
                     *(found.directory / f"{login}.credentials" for login in found.logins)):
            if not path.is_file():
                raise FileNotFoundError(f"missing secret {path} (make them with `mimic secrets --out DIR`)")
        for path in _paths(found.directory):
            require_private(path)
        return found

    @classmethod
    def load_or_create(cls, directory: Path, robots: Iterable[str] = ()) -> LocalSecrets:
        """The secrets in ``directory``, made there first if it has none (``mimic up``, ``mimic record``), with
        logins for ``robots`` added if it has none for them (before the router that is to know them starts)."""
        robots = list(robots)
        if not secrets_made(directory):
            return cls.create(directory, robots=robots or DEFAULT_ROBOTS)
        found = cls.load(directory)
        found.add_robots(robots)
        return found

    @classmethod
    def load_if_made(cls, directory: Path) -> LocalSecrets | None:
        """The secrets in ``directory``, None if it has none (services on an open bus)."""
        return cls.load(directory) if secrets_made(directory) else None

    @property
    def logins(self) -> list[str]:
        """Every login of the router's dictionary, in its order."""
        lines = (self.directory / "users.txt").read_text().splitlines()
        return [line.partition(":")[0] for line in lines if line.strip()]

    @property
    def robots(self) -> list[str]:
        """The robots this directory has plant and teleop logins for."""
        return robots_of(self.logins)

    def add_robots(self, robots: Iterable[str]) -> None:
        """Logins for the ``robots`` this directory has none for (the others' stay as they are); a router started
        before knows none of them. ``ValueError`` with TLS files: new certificates need ``mimic secrets --force``."""
        have = self.robots
        new = [robot for robot in dict.fromkeys(robots) if robot not in have]
        if not new:
            return
        if self.tls:
            raise ValueError(f"{self.directory} has no logins for robot(s) {new} and holds TLS certificates: make "
                             f"them all again with `mimic secrets --out {self.directory} --force --tls --robots "
                             f"{','.join(have + new)}`")
        added = [login for login in identities(new) if login not in self.logins]
        passwords = {login: random_tokens.token_urlsafe(24) for login in added}
        for login, password in passwords.items():
            _write_private(self.directory / f"{login}.credentials", f"{login}:{password}\n")
        users = (self.directory / "users.txt").read_text()
        _write_private(self.directory / "users.txt", users + "".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
        _write_private(self.directory / "acl.json5", render_acl(have + new))

    def give_to(self, uid: int, gid: int) -> None:
        """Make ``uid:gid`` the owner of every path (docker-compose.yml's containers run as uid 1000)."""
        for path in _paths(self.directory):
            os.chown(path, uid, gid)

    @property
    def tls(self) -> bool:
        return (self.directory / "tls" / "ca.pem").is_file()

    @property
    def trainer_token(self) -> str:
        return (self.directory / "trainer.token").read_text().strip()

    def signer(self) -> ModelSigner:
        """The trainer's model signer."""
        return ModelSigner.from_file(self.directory / "model-signing.key")

    def _credentials(self, login: str) -> Path:
        path = self.directory / f"{login}.credentials"
        if not path.is_file():
            raise FileNotFoundError(f"no login {login!r} in {self.directory} (it has robots {self.robots}): make "
                                    f"the robot's with `mimic secrets --out DIR --force --robots ...`, or start "
                                    f"`mimic up` for it")
        return path

    def auth(self, role: str, robot: str | None = None) -> BusAuth:
        """The bus identity of a client of ``role`` (on ``robot``, for the plant and teleop roles: one login per
        robot), with this directory's TLS files if it has them (with ``mtls``, its client certificate too)."""
        login = identity(role, robot)
        user, password = read_credentials(self._credentials(login))
        return BusAuth(user=user, password=password, **self._tls_files(login, self.mtls))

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

    def child_env(self, service: str, robot: str | None = None) -> dict[str, str]:
        """The environment of ``python -m services.<service>`` on ``robot``: its own credentials and nothing of
        anyone else's (the plant and teleop: their robot's login; the router: the dictionary and the ACL; the
        trainer: the signing key and token; a policy: the verify key)."""
        role = SERVICE_ROLES.get(service, "experiment")
        login = identity(role, robot if ROLES[role].per_robot else None)
        if service == "router":
            env = dataclasses.replace(self.router_auth(), user=None, password=None).env()
        else:
            env = BusAuth(**self._tls_files(login, self.mtls)).env()
        env[CREDENTIALS_ENV] = str(self._credentials(login))  # the password stays in its file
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


def throwaway_secrets(stack: contextlib.ExitStack, robots: Iterable[str] = DEFAULT_ROBOTS) -> LocalSecrets:
    """Fresh secrets for one run on ``robots``, in a temporary directory removed when ``stack`` closes."""
    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mimic-secrets-")))
    return LocalSecrets.create(folder, robots=robots)


def write_certificates(folder: Path, router_hosts: tuple[str, ...] = DEFAULT_ROUTER_HOSTS,
                       logins: Iterable[str] = tuple(identities(DEFAULT_ROBOTS)), days: int = 365) -> None:
    """A CA (``ca.pem``; its key ``ca.key``), the router's certificate for ``router_hosts`` and one client
    certificate per login (``router`` among them), all ECDSA P-256 and valid for ``days``; the certificates of
    logins no longer made are removed."""
    logins = list(logins)
    for stale in [*folder.glob("*.pem"), *folder.glob("*.key")] if folder.is_dir() else []:
        if stale.stem not in logins and stale.stem != "ca":
            stale.unlink()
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

    for stem in logins:  # the router's own among them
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
