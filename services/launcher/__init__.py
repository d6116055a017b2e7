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

A child's output is copied line by line to our stderr with a ``[name]`` prefix, and its last ``TAIL_LINES`` lines
are kept to say why it died. With ``restart=True`` a child that exits is started again, as systemd's
``Restart=always`` would: after 1 s, doubling with each exit up to ``MAX_BACKOFF`` seconds, back to 1 s once it has
run ``HEALTHY_SECONDS``; one that was started ``START_LIMIT_BURST`` times within ``START_LIMIT_SECONDS`` is given up
(systemd's ``StartLimitBurst``/``StartLimitIntervalSec``), and ``watch`` then returns 1 naming it and its last
output. Stopping sends SIGTERM to every child but the router at once, then to the router (the others close their
sessions through it), then SIGKILL after a grace period.

Children die with their supervisor, SIGKILL included: each is started with the kernel's parent-death signal
(``PR_SET_PDEATHSIG``, SIGKILL). The kernel sends it when the *thread* that forked the child ends, so every child is
forked by one thread that lives as long as this process (``_Spawner``), never by the restart monitor or a caller's
short-lived thread. (The trainer's own pool workers watch their parent themselves: services/trainer/jobs.py.)
"""

from __future__ import annotations

import collections
import ctypes
import os
import queue
import random
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from concurrent.futures import Future
from pathlib import Path

import zenoh

from services.launcher.ports import endpoint_address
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
#: a child started this many times within ``START_LIMIT_SECONDS`` is not restarted again (systemd's defaults)
START_LIMIT_BURST = 5
START_LIMIT_SECONDS = 60.0
#: lines of a child's output kept to report why it died
TAIL_LINES = 12

#: prctl(2) option: the signal a process gets when the thread that forked it ends
PR_SET_PDEATHSIG = 1
_prctl = ctypes.CDLL(None, use_errno=True).prctl if sys.platform.startswith("linux") else None


def _die_with(parent: int):
    """A ``preexec_fn``: in the forked child, ask the kernel for SIGKILL when its parent goes, and go at once if
    the parent went already (between the fork and the call). Resolved before the fork, it only makes two calls."""

    def preexec() -> None:
        if _prctl is not None:
            _prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent:
            os._exit(1)

    return preexec


class _Spawner:
    """Forks every child of this process from one daemon thread that never ends (see the module docstring)."""

    def __init__(self) -> None:
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None

    def popen(self, command: list[str], **options) -> subprocess.Popen:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._serve, name="mimic-spawner", daemon=True)
                self._thread.start()
        done: Future = Future()
        self._requests.put((command, options, done))
        return done.result()

    def _serve(self) -> None:
        while True:
            command, options, done = self._requests.get()
            try:
                done.set_result(subprocess.Popen(command, preexec_fn=_die_with(os.getpid()), **options))
            except BaseException as error:  # handed to the caller, whose thread raises it
                done.set_exception(error)


_spawner = _Spawner()


def spawn(command: list[str], **options) -> subprocess.Popen:
    """``subprocess.Popen(command, **options)`` for a child that is no service (say, a load generator): forked by
    the spawner thread, so it too dies with this process, SIGKILL included."""
    return _spawner.popen(command, **options)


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
        #: exit codes of each child's processes that ended, oldest first (seen by the restart monitor)
        self.exit_codes: dict[str, list[int]] = {}
        #: (name, exit code, its last lines of output) of the first child given up after too many restarts
        self.failed: tuple[str, int, list[str]] | None = None
        self._given_up: set[str] = set()
        self._commands: dict[str, list[str]] = {}
        self._started: dict[str, float] = {}
        self._starts: dict[str, collections.deque] = {}
        self._tails: dict[str, collections.deque] = {}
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

    def _pump(self, name: str, stream, tail: collections.deque) -> None:
        for line in stream:
            tail.append(line.rstrip("\n"))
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
        child = _spawner.popen(self._commands[name], env=self._env(name), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, text=True, bufsize=1,
                               start_new_session=True)
        self.children[name] = child
        self._started[name] = time.monotonic()
        self._starts.setdefault(name, collections.deque(maxlen=START_LIMIT_BURST)).append(self._started[name])
        self._tails[name] = tail = collections.deque(maxlen=TAIL_LINES)
        pump = threading.Thread(target=self._pump, args=(name, child.stdout, tail), name=f"pump-{name}-{child.pid}",
                                daemon=True)
        pump.start()
        self._pumps.append(pump)

    def last_output(self, name: str) -> list[str]:
        """The last lines ``name``'s latest process wrote (after it exited: once they are all read)."""
        child = self.children.get(name)
        if child is not None and child.poll() is not None:
            for pump in self._pumps:
                if pump.name == f"pump-{name}-{child.pid}":
                    pump.join(timeout=1.0)
        return list(self._tails.get(name, ()))

    def _why(self, name: str) -> str:
        lines = self.last_output(name)
        return "; its last output:\n    " + "\n    ".join(lines) if lines else " (it wrote nothing)"

    def _restart_exited(self) -> None:
        """Monitor thread: start every exited child again after its back-off, unless it started too often."""
        due: dict[str, float] = {}
        backoff: dict[str, float] = {}
        while not self._stopping.wait(0.1):
            now = time.monotonic()
            with self._lock:
                for name, child in list(self.children.items()):
                    if child.poll() is None or self._stopping.is_set() or name in self._given_up:
                        continue
                    starts = self._starts[name]
                    if name not in due and len(starts) == START_LIMIT_BURST and now - starts[0] < START_LIMIT_SECONDS:
                        self.exit_codes.setdefault(name, []).append(child.returncode)
                        self._given_up.add(name)
                        self.failed = self.failed or (name, child.returncode, self.last_output(name))
                        sys.stderr.write(f"mimic: {name} exited with code {child.returncode}, started "
                                         f"{START_LIMIT_BURST} times within {START_LIMIT_SECONDS:.0f} s: giving up on "
                                         f"it{self._why(name)}\n")
                        continue
                    if name not in due:
                        self.exit_codes.setdefault(name, []).append(child.returncode)
                        ran = now - self._started[name]
                        backoff[name] = 1.0 if ran >= HEALTHY_SECONDS else min(2 * backoff.get(name, 0.5), MAX_BACKOFF)
                        due[name] = now + backoff[name]
                        sys.stderr.write(f"mimic: {name} exited with code {child.returncode}; restarting it in "
                                         f"{backoff[name]:.0f} s\n")
                    elif now >= due[name]:
                        del due[name]
                        self.restarts[name] = self.restarts.get(name, 0) + 1
                        self._launch(name)

    def wait_alive(self, timeout: float = 30.0, health_urls: dict[str, str] | None = None,
                   stop: threading.Event | None = None) -> None:
        """Block until every child's liveliness token is visible and each URL of ``health_urls`` (service name ->
        URL, e.g. the trainer's ``/healthz``, whose token may come before its HTTP server listens) answers 200, or
        until ``stop`` is set; ``RuntimeError`` naming the service and its last output if one exits meanwhile, or
        when time runs out."""
        deadline = time.monotonic() + timeout
        wanted = set(self.children)
        exits_before = {name: len(codes) for name, codes in self.exit_codes.items()}
        conf = client_config([self.endpoint], wait_seconds=timeout, auth=self.client_auth)
        with zenoh.open(conf) as session:
            while True:
                for name, child in list(self.children.items()):
                    codes = self.exit_codes.get(name, [])
                    if child.poll() is not None or len(codes) > exits_before.get(name, 0):
                        code = child.returncode if child.returncode is not None else codes[-1]
                        raise RuntimeError(f"{name} exited during start-up (code {code}){self._why(name)}")
                urls = health_urls or {}
                healthy = {name for name in alive_services(session, self.robot)
                           if name not in urls or answers(urls[name])}
                if wanted <= healthy or (stop is not None and stop.is_set()):
                    return
                if time.monotonic() > deadline:
                    raise RuntimeError(f"{', '.join(sorted(wanted - healthy))} not alive after {timeout:.0f} s")
                time.sleep(0.1)

    def watch(self, stop: threading.Event) -> int:
        """Wait until ``stop`` is set (0), or a child exits without ``restart``, or with it is given up (1, after
        naming it)."""
        while not stop.wait(0.2):
            if self.restart:
                if self.failed is not None:
                    return 1
                continue
            for name, child in self.children.items():
                if child.poll() is not None:
                    sys.stderr.write(f"mimic: {name} exited with code {child.returncode}; stopping the others\n")
                    return 1
        return 0

    def stop(self, grace: float = 5.0) -> None:
        """SIGTERM every child but the router at once, then the router (their sessions close through it); SIGKILL
        whoever still runs ``grace`` seconds after. SIGTERM, not SIGINT: every service stops on either once its
        handlers are in, and one still importing then ends quietly, where SIGINT would print its
        ``KeyboardInterrupt`` traceback."""
        self._stopping.set()
        if self._monitor is not None:
            self._monitor.join()
            self._monitor = None
        services = [child for name, child in self.children.items() if name != "router"]
        for wave in (services, [self.children["router"]] if "router" in self.children else []):
            interrupt(wave, grace, signal.SIGTERM)
        for pump in self._pumps:
            pump.join(timeout=1.0)
        self.children.clear()
        self._pumps.clear()


def interrupt(processes: list[subprocess.Popen], grace: float, signum: int = signal.SIGINT) -> None:
    """Send ``signum`` (default SIGINT, a Ctrl-C) to every process still running, at once, and SIGKILL whoever
    still runs ``grace`` seconds later."""
    for process in processes:
        if process.poll() is None:
            process.send_signal(signum)
    deadline = time.monotonic() + grace
    for process in processes:
        try:
            process.wait(max(deadline - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def answers(url: str) -> bool:
    """Whether an HTTP GET of ``url`` answers 200 within a second."""
    try:
        with urllib.request.urlopen(url, timeout=1.0) as response:
            return response.status == 200
    except (urllib.error.URLError, OSError):
        return False


def alive_services(session: zenoh.Session, robot: str) -> set[str]:
    """Names of the services whose liveliness token for ``robot`` is currently declared."""
    replies = session.liveliness().get(keys.alive_key(robot, "*"), timeout=1.0)
    return {keys.service_of_alive(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None}


def run_stack(names: list[str], endpoint: str, robot: str, data_dir: Path, stop: threading.Event,
              extra_env: dict[str, str] | None = None, timeout: float = 30.0, secrets: LocalSecrets | None = None,
              health_urls: dict[str, str] | None = None, args: dict[str, list[str]] | None = None) -> int:
    """Start ``names`` (with ``args``, see ``Supervisor.start``), wait until all are alive (and ``health_urls``
    answer, see ``Supervisor.wait_alive``), then stream their logs until ``stop`` is set (0; a child that exits
    meanwhile is restarted) or one fails to start or keeps exiting (1, everything stopped)."""
    with Supervisor(endpoint, robot, data_dir, extra_env=extra_env, restart=True, secrets=secrets) as group:
        group.start(names, args)
        try:
            group.wait_alive(timeout, health_urls, stop)
        except RuntimeError as error:
            sys.stderr.write(f"mimic up: {error}\nmimic up: stopping everything\n")
            return 1
        if stop.is_set():
            sys.stderr.write("mimic up: stopped during start-up\n")
            return 0
        sys.stderr.write(f"mimic up: {', '.join(names)} alive on {endpoint} (Ctrl-C stops)\n")
        code = group.watch(stop)
        if group.failed is not None:
            name, exit_code, lines = group.failed
            sys.stderr.write(f"mimic up: {name} keeps exiting (last code {exit_code}, last line: "
                             f"{lines[-1] if lines else 'none'}); stopping everything\n")
        return code


def running_services(endpoint: str, robot: str, auth: BusAuth | None = None) -> set[str]:
    """Services alive on ``endpoint`` for ``robot`` (the router included); empty when nothing listens there.
    ``RuntimeError`` when something listens but refuses ``auth`` (a router with other credentials)."""
    try:
        with zenoh.open(client_config([endpoint], wait_seconds=1.0, auth=auth)) as session:
            return alive_services(session, robot) | {"router"}
    except zenoh.ZError:
        try:
            socket.create_connection(endpoint_address(endpoint), timeout=1.0).close()
        except (OSError, ValueError):
            return set()
        raise RuntimeError(f"something listens on {endpoint} but refuses these credentials: is it a router started "
                           "with another data directory's secrets?") from None
