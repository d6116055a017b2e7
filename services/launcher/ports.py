"""Is a TCP port free to listen on, and if not, which process holds it (from ``/proc``, no extra dependency).

    port_problem("127.0.0.1", 8000)   # None, or "127.0.0.1:8000 is in use by pid 4242 (python -m http.server 8000)"

``mimic up`` asks before it starts anything, so a taken port is one clear message rather than a service that
dies on "address already in use" and is restarted forever while something else answers on its port.
"""

from __future__ import annotations

import errno
import os
import socket
from pathlib import Path

#: ``/proc/net`` tables of TCP sockets (IPv4, IPv6) and the state code of a listening socket in them
TCP_TABLES = (Path("/proc/net/tcp"), Path("/proc/net/tcp6"))
LISTEN_STATE = "0A"


def endpoint_address(endpoint: str) -> tuple[str, int]:
    """``"tcp/127.0.0.1:7447"`` (or ``tls/[::1]:7447?...``) -> ``("127.0.0.1", 7447)``; ``ValueError`` if it names
    no host and port."""
    address = endpoint.partition("/")[2].split("?")[0].split("#")[0]
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"endpoint {endpoint!r} names no host:port")
    return host.strip("[]"), int(port)


def in_use(host: str, port: int) -> bool:
    """Whether a listener already holds ``host:port``. Probed with ``SO_REUSEADDR`` as servers bind, so a port
    left in TIME_WAIT by a service that just stopped counts as free; an address not of this host is not ours to
    judge (False)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as probe:
        probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            probe.bind((host, port))
        except OSError as error:
            return error.errno == errno.EADDRINUSE
    return False


def _listening_inodes(port: int) -> set[str]:
    inodes = set()
    for table in TCP_TABLES:
        try:
            rows = table.read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            fields = row.split()
            if len(fields) > 9 and fields[3] == LISTEN_STATE and int(fields[1].rpartition(":")[2], 16) == port:
                inodes.add(fields[9])
    return inodes


#: characters of a command line quoted in a message
COMMAND_CHARS = 100


def _command_line(pid: int) -> str:
    try:
        words = Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return "?"
    text = " ".join(word for word in words if word)
    return text if len(text) <= COMMAND_CHARS else text[:COMMAND_CHARS - 3] + "..."


def holders(port: int) -> list[int]:
    """Pids of the processes with a socket listening on ``port`` (only those this user may look into)."""
    wanted = {f"socket:[{inode}]" for inode in _listening_inodes(port)}
    found = []
    for entry in Path("/proc").iterdir() if wanted else ():
        if not entry.name.isdigit():
            continue
        try:
            if any(os.readlink(fd) in wanted for fd in (entry / "fd").iterdir()):
                found.append(int(entry.name))
        except OSError:
            continue
    return sorted(found)


def describe(pid: int) -> str:
    """``pid 4242 (python -m services.router, started by pid 4200: python -m services.cli up)``."""
    text = f"pid {pid} ({_command_line(pid)}"
    try:
        parent = int(Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[1])
    except (OSError, ValueError, IndexError):
        parent = 1
    if parent > 1:
        text += f", started by pid {parent}: {_command_line(parent)}"
    return text + ")"


def port_problem(host: str, port: int) -> str | None:
    """None when ``host:port`` is free to listen on, else a sentence saying it is taken and, if this user can
    see it, by which process."""
    if not in_use(host, port):
        return None
    pids = holders(port)
    who = ", ".join(describe(pid) for pid in pids) if pids else "a process this user cannot see"
    return f"{host}:{port} is in use by {who}"
