"""A throw-away PostgreSQL server for the tests: initdb + pg_ctl in a temporary folder.

PostgreSQL refuses to run as root, so as root the server runs as ``nobody`` (the data
folder is chown'ed to it; ``subprocess`` drops the privileges).  It listens on a free port
of 127.0.0.1 with trust authentication, and is stopped (immediate mode) and deleted after.
"""

from __future__ import annotations

import contextlib
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

BIN = Path(os.environ.get("FORCERL_PG_BIN", "/usr/lib/postgresql/15/bin"))


def available() -> bool:
    return (BIN / "initdb").is_file() and (BIN / "pg_ctl").is_file()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


_stops: dict[str, Callable[[], object]] = {}


def stop(url: str) -> None:
    """Stop the server of ``url`` now (immediate mode), as a crash or an operator would."""
    _stops[url]()


@contextlib.contextmanager
def postgres_server(db: str = "sweeps") -> Iterator[str]:
    """Start a server; yield the URL of a fresh database ``db`` on it."""
    root = Path(tempfile.mkdtemp(prefix="forcerl-pg-"))
    as_user: dict[str, int] = {}
    if os.geteuid() == 0:
        nobody = pwd.getpwnam("nobody")
        as_user = {"user": nobody.pw_uid, "group": nobody.pw_gid}
        os.chown(root, nobody.pw_uid, nobody.pw_gid)
    root.chmod(0o700)
    data, port = root / "data", _free_port()
    env = {"PATH": os.environ.get("PATH", ""), "LC_ALL": "C.UTF-8", "HOME": str(root)}
    run = {"check": True, "capture_output": True, "env": env, "cwd": root, **as_user}
    try:
        subprocess.run([BIN / "initdb", "-D", data, "-U", "forcerl", "--auth=trust",
                        "--no-sync", "-E", "UTF8"], **run)
        subprocess.run([BIN / "pg_ctl", "-D", data, "-l", root / "server.log", "-w", "-t", "30",
                        "-o", f"-p {port} -k {root} -c listen_addresses=127.0.0.1 "
                        "-c fsync=off -c max_connections=50", "start"], **run)
        import psycopg

        with psycopg.connect(f"host=127.0.0.1 port={port} user=forcerl dbname=postgres",
                             autocommit=True, connect_timeout=10) as conn:
            conn.execute(f"CREATE DATABASE {db}")
        url = f"postgresql://forcerl@127.0.0.1:{port}/{db}"
        _stops[url] = lambda: subprocess.run([BIN / "pg_ctl", "-D", data, "-m", "immediate",
                                              "stop"], **run)
        yield url
    finally:
        _stops.pop(f"postgresql://forcerl@127.0.0.1:{port}/{db}", None)
        with contextlib.suppress(subprocess.CalledProcessError, FileNotFoundError):
            subprocess.run([BIN / "pg_ctl", "-D", data, "-m", "immediate", "stop"], **run)
        shutil.rmtree(root, ignore_errors=True)
