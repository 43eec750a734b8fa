"""A throwaway PostgreSQL server for the tests: ``initdb`` in a temporary folder, ``pg_ctl start`` on a free port.

``postgres_cluster()`` yields a ``PostgresCluster`` (``new_database()`` → SQLAlchemy URL of a fresh, empty database)
and stops and removes the cluster afterwards. It raises ``PostgresUnavailable`` with the concrete reason (binaries
not found, no ``postgres`` user to run them as root, the exact ``initdb`` / ``pg_ctl`` error) where no server can be
had; the fixtures turn that into a skip carrying the reason.
"""

from __future__ import annotations

import contextlib
import glob
import itertools
import os
import pwd
import re
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["PostgresCluster", "PostgresUnavailable", "find_pg_bin", "postgres_cluster"]


class PostgresUnavailable(RuntimeError):
    """No PostgreSQL server can be started here; the message says why."""


def find_pg_bin() -> Path:
    """The folder holding ``initdb`` and ``pg_ctl``: Debian's ``/usr/lib/postgresql/<newest>/bin``, else ``PATH``."""

    def version(path: str) -> tuple[int, ...]:
        found = re.search(r"postgresql/([\d.]+)/bin", path)
        return tuple(int(p) for p in found.group(1).split(".") if p) if found else ()

    candidates = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), key=version, reverse=True)
    on_path = shutil.which("initdb")
    if on_path:
        candidates.append(on_path)
    for initdb in candidates:
        folder = Path(initdb).parent
        if (folder / "pg_ctl").exists():
            return folder
    raise PostgresUnavailable(
        "PostgreSQL binaries not found (no /usr/lib/postgresql/*/bin/initdb with pg_ctl beside it, no initdb on "
        "PATH); install Debian's `postgresql` package"
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _tail(text: str, lines: int = 15) -> str:
    return "\n".join(text.strip().splitlines()[-lines:])


@dataclass
class PostgresCluster:
    """A running server: ``trust`` authentication for the superuser ``postgres`` on ``127.0.0.1:port``."""

    port: int
    driver: str = "psycopg2"
    _names: Iterator[int] = field(default_factory=itertools.count)

    def url(self, database: str) -> str:
        return f"postgresql+{self.driver}://postgres@127.0.0.1:{self.port}/{database}"

    def new_database(self) -> str:
        """Create an empty database; return its SQLAlchemy URL."""
        import sqlalchemy

        name = f"lfp_test_{next(self._names)}"
        engine = sqlalchemy.create_engine(self.url("postgres"), isolation_level="AUTOCOMMIT")
        try:
            with engine.connect() as connection:
                connection.execute(sqlalchemy.text(f'CREATE DATABASE "{name}"'))
        finally:
            engine.dispose()
        return self.url(name)


@contextlib.contextmanager
def postgres_cluster() -> Iterator[PostgresCluster]:
    """Start a throwaway server (see module docstring); stop it and delete its files on exit."""
    try:
        import psycopg2  # noqa: F401  # SQLAlchemy's default driver for postgresql:// URLs
    except ImportError as error:
        raise PostgresUnavailable(
            f"no PostgreSQL driver for SQLAlchemy: {error} (pip install psycopg2-binary)"
        ) from error
    bin_dir = find_pg_bin()
    runner: list[str] = []
    owner: pwd.struct_passwd | None = None
    if os.geteuid() == 0:  # the server refuses to run as root: run it as the `postgres` system user
        try:
            owner = pwd.getpwnam("postgres")
        except KeyError:
            raise PostgresUnavailable("running as root and there is no `postgres` user to run the server as") from None
        runner = ["runuser", "-u", "postgres", "--"]
    root = Path(tempfile.mkdtemp(prefix="lfp-pg-"))  # under /tmp: pytest's own tmp folders are closed to others
    try:
        if owner is not None:
            os.chown(root, owner.pw_uid, owner.pw_gid)
        data, log = root / "data", root / "server.log"

        def run(*args: str, what: str) -> None:
            try:
                done = subprocess.run(
                    [*runner, *args], cwd=root, capture_output=True, text=True, timeout=60, check=False
                )
            except (OSError, subprocess.TimeoutExpired) as error:
                raise PostgresUnavailable(f"{what} failed: {error}") from error
            if done.returncode != 0:
                server_log = log.read_text(errors="replace") if log.exists() else ""
                details = _tail(done.stdout + done.stderr + "\n" + server_log)
                raise PostgresUnavailable(f"{what} failed (exit {done.returncode}):\n{details}")

        run(str(bin_dir / "initdb"), "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync",
            what="initdb")  # fmt: skip
        port = _free_port()
        options = f"-c listen_addresses=127.0.0.1 -p {port} -k {root} -c fsync=off -c full_page_writes=off"
        run(str(bin_dir / "pg_ctl"), "-D", str(data), "-l", str(log), "-o", options, "-w", "-t", "30", "start",
            what="pg_ctl start")  # fmt: skip
        try:
            yield PostgresCluster(port)
        finally:
            with contextlib.suppress(PostgresUnavailable):
                run(str(bin_dir / "pg_ctl"), "-D", str(data), "-m", "immediate", "-w", "stop", what="pg_ctl stop")
    finally:
        shutil.rmtree(root, ignore_errors=True)
