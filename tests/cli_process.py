"""``quietframe`` commands in real processes that start without the import's seconds.

A fresh interpreter spends ~6 s importing Ax, BoTorch and torch before a command does anything,
and the suite starts dozens of commands. The processes here are forked from a server process
that imported those once (multiprocessing's ``forkserver``: the server has run no torch code,
so forking it is safe): each command is still a process of its own, with its own pid, state and
exit status, killed by real signals, its stdout and stderr read from files once it has ended.
It ends as multiprocessing's processes do (``sys.exit`` of the command's status, the standard
streams flushed, then ``os._exit``): ``atexit`` handlers do not run, and quietframe registers
none. Tests of what a fresh interpreter itself does (what ``status`` imports, the allocator's start-up,
Ctrl-C's exit status) keep :mod:`subprocess`.
"""

from __future__ import annotations

import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

# What a campaign's process imports; the server imports it once for every command it forks.
PRELOAD = ["agent.cli", "agent.campaign", "agent.ax_engine", "agent.model.acquisition", "agent.polish"]

_context: multiprocessing.context.ForkServerContext | None = None


def _server() -> multiprocessing.context.ForkServerContext:
    global _context
    if _context is None:
        _context = multiprocessing.get_context("forkserver")
        _context.set_forkserver_preload(PRELOAD)
    return _context


def _command(argv: list[str], folder: str, cwd: str | None) -> None:
    """The forked process: the command's output to files, then ``quietframe ARGV``."""
    if cwd is not None:
        os.chdir(cwd)
    for fd, name in ((1, "stdout"), (2, "stderr")):
        out = os.open(os.path.join(folder, name), os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(out, fd)
        os.close(out)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    from agent.cli import main

    sys.argv = ["quietframe", *argv]
    sys.exit(main(argv))


class CliProcess:
    """``quietframe ARGV`` running in its own process (the :class:`subprocess.Popen` calls the
    tests use: ``pid``, ``poll``, ``send_signal``, ``wait``, ``communicate``, ``returncode``)."""

    def __init__(self, argv: Sequence[str], cwd: str | os.PathLike[str] | None = None) -> None:
        self.args = [str(a) for a in argv]
        self._folder = tempfile.mkdtemp(prefix="qf-cli-")
        self._process = _server().Process(target=_command,
                                          args=(self.args, self._folder, None if cwd is None else str(cwd)))
        self._process.start()
        self.pid = self._process.pid
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None and not self._process.is_alive():
            self._process.join()
            self.returncode = self._process.exitcode
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            os.kill(self.pid, sig)

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        if self.poll() is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return self.returncode  # type: ignore[return-value]

    def communicate(self, timeout: float | None = None) -> tuple[str, str]:
        """Wait for the end (kill it after ``timeout`` s), then its stdout and stderr."""
        try:
            self.wait(timeout)
        except subprocess.TimeoutExpired:
            self.send_signal(signal.SIGKILL)
            self.wait()
            raise
        finally:
            if self.returncode is not None:
                self._read()
        return self.stdout, self.stderr

    def _read(self) -> None:
        if not hasattr(self, "stdout"):
            folder = Path(self._folder)
            self.stdout, self.stderr = ((folder / name).read_text(encoding="utf-8", errors="replace")
                                        if (folder / name).exists() else "" for name in ("stdout", "stderr"))
            shutil.rmtree(folder, ignore_errors=True)


def run_cli(argv: Sequence[str], *, cwd: str | os.PathLike[str] | None = None,
            timeout: float = 600.0) -> subprocess.CompletedProcess:
    """``quietframe ARGV`` to its end in its own process, as :func:`subprocess.run` with
    ``capture_output=True, text=True`` would run it."""
    proc = CliProcess(argv, cwd)
    out, err = proc.communicate(timeout=timeout)
    return subprocess.CompletedProcess(proc.args, proc.returncode or 0, out, err)
