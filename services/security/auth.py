"""A process's identity on the bus: its Zenoh username and password, TLS files, and (for the router) the user
dictionary and the access-control file, read from the environment, never from the command line.

    auth = BusAuth.from_env()            # MIMIC_ZENOH_CREDENTIALS_FILE or MIMIC_ZENOH_USER/_PASSWORD, TLS paths
    auth.apply(conf, router=False)       # into a zenoh.Config

| variable | who | what |
|---|---|---|
| ``MIMIC_ZENOH_CREDENTIALS_FILE`` | clients | a file holding ``user:password`` (one line) |
| ``MIMIC_ZENOH_USER``, ``MIMIC_ZENOH_PASSWORD`` | clients | the same, from the environment |
| ``MIMIC_ZENOH_USERS_FILE`` | router | Zenoh's user/password dictionary (``user:password`` per line) |
| ``MIMIC_ZENOH_ACL_FILE`` | router | the access-control section (deploy/acl.json5) |
| ``MIMIC_ZENOH_TLS_ROOT_CA`` | all | the CA certificate that signed the router's (and, with mTLS, the clients') |
| ``MIMIC_ZENOH_TLS_CERTIFICATE``, ``MIMIC_ZENOH_TLS_PRIVATE_KEY`` | all | this process's certificate and key |
| ``MIMIC_ZENOH_TLS_MTLS`` | all | ``1``: the router asks every client for a certificate signed by the CA |

A secret file (credentials, the user dictionary, a TLS private key) readable by its group or anyone else is
refused, as ssh refuses such a key: ``require_private`` raises a ``ValueError`` naming the file and the fix
(``chmod 600``), so a service never starts on a secret others may have read.
"""

from __future__ import annotations

import json
import os
import stat
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import zenoh

CREDENTIALS_ENV = "MIMIC_ZENOH_CREDENTIALS_FILE"
_ENV = {
    "credentials_file": CREDENTIALS_ENV,
    "users_file": "MIMIC_ZENOH_USERS_FILE",
    "acl_file": "MIMIC_ZENOH_ACL_FILE",
    "root_ca": "MIMIC_ZENOH_TLS_ROOT_CA",
    "certificate": "MIMIC_ZENOH_TLS_CERTIFICATE",
    "private_key": "MIMIC_ZENOH_TLS_PRIVATE_KEY",
}
USER_ENV, PASSWORD_ENV, MTLS_ENV = "MIMIC_ZENOH_USER", "MIMIC_ZENOH_PASSWORD", "MIMIC_ZENOH_TLS_MTLS"
#: every variable this module reads, so a launcher can give a child exactly its own
ENV_NAMES = (*_ENV.values(), USER_ENV, PASSWORD_ENV, MTLS_ENV)


def require_private(path: Path) -> Path:
    """``path`` when only its owner may read it (a file without group or other bits, a folder likewise);
    ``ValueError`` naming it and the fix otherwise."""
    mode = stat.S_IMODE(os.stat(path).st_mode)
    if mode & 0o077:
        fix = "700" if Path(path).is_dir() else "600"
        raise ValueError(f"permissions {mode:04o} for {str(path)!r} are too open: a secret must be readable by its "
                         f"owner only; chmod {fix} {path}")
    return Path(path)


def read_credentials(path: Path) -> tuple[str, str]:
    """``(user, password)`` from a ``user:password`` file readable by its owner only; ``ValueError`` saying what
    is wrong."""
    text = require_private(path).read_text().strip()
    user, sep, password = text.partition(":")
    if not sep or not user or not password or "\n" in text:
        raise ValueError(f"{path}: expected one line 'user:password'")
    return user, password


@dataclass(frozen=True)
class BusAuth:
    """Credentials and TLS files of one process; every field is optional (none: a plain, open session)."""

    user: str | None = None
    password: str | None = None
    users_file: Path | None = None
    acl_file: Path | None = None
    root_ca: Path | None = None
    certificate: Path | None = None
    private_key: Path | None = None
    mtls: bool = False

    @classmethod
    def from_env(cls, env: Mapping[str, str] | None = None) -> BusAuth:
        env = os.environ if env is None else env
        paths = {name: Path(env[var]) for name, var in _ENV.items() if env.get(var)}
        user, password = env.get(USER_ENV) or None, env.get(PASSWORD_ENV) or None
        credentials = paths.pop("credentials_file", None)
        if credentials is not None:
            user, password = read_credentials(credentials)
        if (user is None) != (password is None):
            raise ValueError(f"set both {USER_ENV} and {PASSWORD_ENV}, or neither")
        for secret in ("users_file", "private_key"):  # the CA, certificates and the ACL are not secret
            if secret in paths:
                require_private(paths[secret])
        return cls(user=user, password=password, mtls=env.get(MTLS_ENV, "0") == "1", **paths)

    def env(self) -> dict[str, str]:
        """The environment that gives a child process exactly this identity (every variable set, empty if
        unused, so nothing of the parent's leaks through)."""
        out = dict.fromkeys(ENV_NAMES, "")
        for field in fields(self):
            value = getattr(self, field.name)
            if field.name in _ENV and value is not None:
                out[_ENV[field.name]] = str(value)
        if self.user is not None:
            out[USER_ENV], out[PASSWORD_ENV] = self.user, self.password or ""
        out[MTLS_ENV] = "1" if self.mtls else "0"
        return out

    def apply(self, conf: zenoh.Config, router: bool) -> zenoh.Config:
        """Insert authentication, TLS and (router) access control into ``conf``."""
        if self.user is not None:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        if router and self.users_file is not None:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(self.users_file)))
        if router and self.acl_file is not None:
            conf.insert_json5("access_control", Path(self.acl_file).read_text())
        tls = {"root_ca_certificate": self.root_ca, "enable_mtls": self.mtls}
        # a router's certificate also serves the links it opens to other routers
        for side in ("listen", "connect") if router else ("connect",):
            if self.certificate is not None:
                tls |= {f"{side}_certificate": self.certificate, f"{side}_private_key": self.private_key}
        for name, value in tls.items():
            if value is not None and value is not False:
                conf.insert_json5(f"transport/link/tls/{name}", json.dumps(str(value) if isinstance(value, Path)
                                                                             else value))
        return conf
