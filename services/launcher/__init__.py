"""Start mimic services as child processes, wait until they are alive, stream their logs, stop them cleanly.

    with Supervisor(endpoint="tcp/127.0.0.1:7447", robot="hex1", data_dir=Path("data")) as group:
        group.start(["router", "plant", "logger", "teleop"])     # each `python -m services.<name>`
        group.wait_alive(timeout=30)                             # their liveliness tokens are seen
        group.watch(stop)                                        # until `stop` is set or a child dies

    run_stack(["router", "plant", "logger", "trainer"], endpoint, "hex1", Path("data"), stop=stop)   # `mimic up`

With ``secrets`` (services/security/local.py) every child runs with its own role's credentials only (the router
with the user dictionary and the access-control policy, the trainer with the signing key and write token, a
policy with the verify key), and ``client_auth`` is this process's identity (role ``experiment``). Without, the
bus is open and models travel unsigned (``MIMIC_INSECURE_UNSIGNED_MODELS=1``): for tests of other things.

A child's output is copied line by line to our stderr with a ``[name]`` prefix. With ``restart=True`` a child
that exits is started again, as systemd's ``Restart=always`` would: after 1 s, doubling with each exit up to
``MAX_BACKOFF`` seconds, back to 1 s once it has run ``HEALTHY_SECONDS``. Stopping sends SIGINT in reverse start
order (so the logger closes its file before the plant and router go), then SIGKILL after a grace period.
"""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import zenoh

from services.security.auth import BusAuth
from services.security.local import INSECURE_MODELS_ENV, LocalSecrets
from services.zenoh_util import client_config
from shared import keys

#: what ``mimic record`` needs running: router, a plant, its logger and the expert teleop (in start order)
RECORDING_SERVICES = ("router", "plant", "logger", "teleop")
#: seconds between a child's exit and its restart: 1, 2, 4, ... up to this
MAX_BACKOFF = 30.0
#: a child that ran this long before exiting is restarted after 1 s again
HEALTHY_SECONDS = 60.0


#: where the kernel says which local ports outgoing connections take
EPHEMERAL_RANGE_FILE = Path("/proc/sys/net/ipv4/ip_local_port_range")
#: the lowest port ``free_port`` hands out
LOWEST_FREE_PORT = 10_000


def free_port() -> int:
    """A loopback TCP port free now, for a service to listen on. Drawn below the kernel's ephemeral range where
    there is one: a port the kernel picks for ``bind(0)`` comes from that range, so any outgoing connection (every
    Zenoh client opens some) may take it before the service binds it."""
    try:
        first_ephemeral = int(EPHEMERAL_RANGE_FILE.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        first_ephemeral = LOWEST_FREE_PORT
    draw = random.SystemRandom()
    for _ in range(100 if first_ephemeral > LOWEST_FREE_PORT else 0):
        port = draw.randrange(LOWEST_FREE_PORT, first_ephemeral)
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
            try:
                probe.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Supervisor:
    """A group of child services sharing one router endpoint, one robot and one data directory."""

    def __init__(self, endpoint: str, robot: str, data_dir: Path, extra_env: dict[str, str] | None = None,
                 echo: bool = True, restart: bool = False, secrets: LocalSecrets | None = None):
        self.secrets = secrets
        self.restart = restart
        self.endpoint = endpoint
        self.robot = keys.validate_robot(robot)
        self.data_dir = Path(data_dir)
        self.extra_env = dict(extra_env or {})
        self.echo = echo
        self.children: dict[str, subprocess.Popen] = {}
        self.restarts: dict[str, int] = {}
        self._commands: dict[str, list[str]] = {}
        self._started: dict[str, float] = {}
        self._pumps: list[threading.Thread] = []
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._monitor: threading.Thread | None = None

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def client_auth(self) -> BusAuth | None:
        """The bus identity of this process's own sessions (None: the environment's)."""
        return None if self.secrets is None else self.secrets.auth("experiment")

    @property
    def trainer_token(self) -> str | None:
        """The bearer token the trainer started by this group wants (None: no token)."""
        return None if self.secrets is None else self.secrets.trainer_token

    def _env(self, name: str) -> dict[str, str]:
        env = dict(os.environ)
        env.update(
            MIMIC_ZENOH_CONNECT=self.endpoint,
            MIMIC_ZENOH_LISTEN=self.endpoint,
            MIMIC_ROBOT=self.robot,
            MIMIC_DATA_DIR=str(self.data_dir),
            PYTHONUNBUFFERED="1",
        )
        if self.secrets is None:
            env[INSECURE_MODELS_ENV] = "1"
        else:
            env.update(self.secrets.child_env(name, self.robot))
        env.update(self.extra_env)
        return env

    def _pump(self, name: str, stream) -> None:
        for line in stream:
            if self.echo:
                sys.stderr.write(f"[{name}] {line}")
                sys.stderr.flush()

    def start(self, names: list[str] | tuple[str, ...], args: dict[str, list[str]] | None = None) -> None:
        """Launch ``python -m services.<name>`` for each name, with optional extra CLI ``args`` per name."""
        for name in names:
            self._commands[name] = [sys.executable, "-m", f"services.{name}", *(args or {}).get(name, [])]
            with self._lock:
                self._launch(name)
        if self.restart and self._monitor is None:
            self._monitor = threading.Thread(target=self._restart_exited, daemon=True)
            self._monitor.start()

    def _launch(self, name: str) -> None:
        child = subprocess.Popen(self._commands[name], env=self._env(name), stdout=subprocess.PIPE,
                                 stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, bufsize=1,
                                 start_new_session=True)
        self.children[name] = child
        self._started[name] = time.monotonic()
        pump = threading.Thread(target=self._pump, args=(name, child.stdout), daemon=True)
        pump.start()
        self._pumps.append(pump)

    def _restart_exited(self) -> None:
        """Monitor thread: start every exited child again after its back-off."""
        due: dict[str, float] = {}
        backoff: dict[str, float] = {}
        while not self._stopping.wait(0.1):
            now = time.monotonic()
            with self._lock:
                for name, child in list(self.children.items()):
                    if child.poll() is None or self._stopping.is_set():
                        continue
                    if name not in due:
                        ran = now - self._started[name]
                        backoff[name] = 1.0 if ran >= HEALTHY_SECONDS else min(2 * backoff.get(name, 0.5), MAX_BACKOFF)
                        due[name] = now + backoff[name]
                        sys.stderr.write(f"mimic: {name} exited with code {child.returncode}; restarting it in "
                                         f"{backoff[name]:.0f} s\n")
                    elif now >= due[name]:
                        del due[name]
                        self.restarts[name] = self.restarts.get(name, 0) + 1
                        self._launch(name)

    def wait_alive(self, timeout: float = 30.0) -> None:
        """Block until every child's liveliness token is visible; ``RuntimeError`` if one dies or time runs out."""
        deadline = time.monotonic() + timeout
        wanted = set(self.children)
        conf = client_config([self.endpoint], wait_seconds=timeout, auth=self.client_auth)
        with zenoh.open(conf) as session:
            while True:
                alive = alive_services(session, self.robot)
                if wanted <= alive:
                    return
                dead = [name for name, child in self.children.items() if child.poll() is not None]
                if dead:
                    raise RuntimeError(f"service(s) {dead} exited during start-up")
                if time.monotonic() > deadline:
                    raise RuntimeError(f"service(s) {sorted(wanted - alive)} not alive after {timeout:.0f} s")
                time.sleep(0.1)

    def watch(self, stop: threading.Event) -> int:
        """Wait until ``stop`` is set (0) or, without ``restart``, a child exits (1, after naming it)."""
        while not stop.wait(0.2):
            if self.restart:
                continue
            for name, child in self.children.items():
                if child.poll() is not None:
                    sys.stderr.write(f"mimic: {name} exited with code {child.returncode}; stopping the others\n")
                    return 1
        return 0

    def stop(self, grace: float = 5.0) -> None:
        """SIGINT every child (last started first), SIGKILL those still running after ``grace`` seconds."""
        self._stopping.set()
        if self._monitor is not None:
            self._monitor.join()
            self._monitor = None
        for name in reversed(list(self.children)):
            child = self.children[name]
            if child.poll() is None:
                child.send_signal(signal.SIGINT)
                try:
                    child.wait(grace)
                except subprocess.TimeoutExpired:
                    child.kill()
                    child.wait()
        for pump in self._pumps:
            pump.join(timeout=1.0)
        self.children.clear()
        self._pumps.clear()


def alive_services(session: zenoh.Session, robot: str) -> set[str]:
    """Names of the services whose liveliness token for ``robot`` is currently declared."""
    replies = session.liveliness().get(keys.alive_key(robot, "*"), timeout=1.0)
    return {keys.service_of_alive(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None}


def run_stack(names: list[str], endpoint: str, robot: str, data_dir: Path, stop: threading.Event,
              extra_env: dict[str, str] | None = None, timeout: float = 30.0, secrets: LocalSecrets | None = None
              ) -> int:
    """Start ``names``, wait until all are alive, then stream their logs until ``stop`` is set (0; a child that
    exits meanwhile is restarted) or one fails to start (1)."""
    with Supervisor(endpoint, robot, data_dir, extra_env=extra_env, restart=True, secrets=secrets) as group:
        group.start(names)
        try:
            group.wait_alive(timeout)
        except RuntimeError as error:
            sys.stderr.write(f"mimic up: {error}\n")
            return 1
        sys.stderr.write(f"mimic up: {', '.join(names)} alive on {endpoint} (Ctrl-C stops)\n")
        return group.watch(stop)


def running_services(endpoint: str, robot: str, auth: BusAuth | None = None) -> set[str]:
    """Services alive on ``endpoint`` for ``robot`` (the router included); empty when nothing listens there.
    ``RuntimeError`` when something listens but refuses ``auth`` (a router with other credentials)."""
    try:
        with zenoh.open(client_config([endpoint], wait_seconds=1.0, auth=auth)) as session:
            return alive_services(session, robot) | {"router"}
    except zenoh.ZError:
        host, _, port = endpoint.partition("/")[2].rpartition(":")
        try:
            socket.create_connection((host, int(port)), timeout=1.0).close()
        except OSError:
            return set()
        raise RuntimeError(f"something listens on {endpoint} but refuses these credentials: is it a router started "
                           "with another data directory's secrets?") from None
