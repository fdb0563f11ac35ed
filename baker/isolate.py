"""Run functions in child processes, so that a native crash (a segfault in a C extension), a hang or
an out-of-memory kill becomes an exception in the caller instead of a dead batch.

- ``run_isolated``: one call in a fresh spawned interpreter (the xatlas unwrap, ``baker chart``).
- ``Worker``: a long-lived child interpreter (``python -m baker.isolate``) that runs calls one after
  another, so a batch pays for importing numpy, trimesh, OpenImageIO, numba and embreex and loading
  the compiled kernels once per worker, not once per job (``baker run``'s pool, baker.batch).
- ``ForkServer``: one spawned interpreter that imports and warms up once, then forks each Worker
  of ``baker run``'s pool on request, so a pool of N workers pays for the imports once, not N times.
  It holds no thread of its own, no Embree device and no thread pool when it forks (the warm-up
  only imports and compiles); its children are the workers, whose exit statuses it reports.
"""

import faulthandler
import gc
import importlib
import multiprocessing
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from datetime import datetime
from multiprocessing.connection import Connection
from pathlib import Path

import baker


class ChildFailed(Exception):
    """The child died before it returned: ``how`` says how ("crashed with SIGSEGV", "exited with
    code 1", "timed out after 5 s"); ``trace`` is the native stack trace (faulthandler), or None."""

    def __init__(self, how: str, trace: str | None = None):
        super().__init__(how)
        self.how, self.trace = how, trace


def run_isolated(function, *args, timeout_s: float = 0, on_event=None, trace_path=None):
    """Return ``function(*args)`` computed in a fresh (spawned) interpreter.

    function : a module-level function (it is pickled by name), as are args and the result.
    timeout_s : seconds before the child is killed (0 = no limit).
    on_event : None, or on_event(*event) for the events the child sends as they happen; the function
        is then called as function(*args, events=send) and calls send(*event) (unbuffered: events
        sent before a crash still arrive).
    trace_path : where the child's faulthandler writes its native stack trace (read into
        ChildFailed.trace, then removed); None: no trace.
    Raises ChildFailed when the child crashes, exits or times out without returning; an exception
    raised by ``function`` itself is re-raised here.
    """
    main = getattr(sys.modules.get("__main__"), "__file__", None)
    if main is not None and not Path(main).is_file():  # e.g. '<stdin>': spawn re-imports the main script
        raise ChildFailed(f"could not start a child process: the main script {main!r} is not a file that the "
                          "child can import (run the script from a file, or use the baker command)")
    context = multiprocessing.get_context("spawn")  # no fork: the parent may hold ray-casting threads
    receiver, sender = context.Pipe(duplex=False)
    child = context.Process(target=_child, args=(sender, function, args, on_event is not None, trace_path))
    deadline = time.perf_counter() + timeout_s if timeout_s else None
    child.start()
    sender.close()
    outcome = None
    try:
        while outcome is None:
            remaining = 1.0 if deadline is None else max(0.0, deadline - time.perf_counter())
            if receiver.poll(remaining):
                try:
                    message = receiver.recv()
                except EOFError:  # the child is gone
                    break
                if message[0] == "event":
                    on_event(*message[1])
                else:
                    outcome = message
            elif deadline is not None and time.perf_counter() >= deadline:
                child.kill()
                child.join()
                raise ChildFailed(f"timed out after {timeout_s:g} s", _read_trace(trace_path))
            elif not child.is_alive() and not receiver.poll():
                break
        child.join()
        if outcome is None:
            code = child.exitcode
            how = f"crashed with {signal.Signals(-code).name}" if code is not None and code < 0 else f"exited with code {code}"
            raise ChildFailed(how, _read_trace(trace_path))
    finally:
        if trace_path is not None:
            Path(trace_path).unlink(missing_ok=True)
    kind, value = outcome
    if kind == "error":
        raise value
    return value


def _read_trace(trace_path):
    path = Path(trace_path) if trace_path is not None else None
    return path.read_text(errors="replace") if path is not None and path.is_file() else None


def _child(sender, function, args, with_events, trace_path):
    if trace_path is not None:
        trace = open(trace_path, "w")  # noqa: SIM115 - must stay open until the process ends
        faulthandler.enable(file=trace)  # a native crash writes the Python stack here

    def send(*event):
        sender.send(("event", event))

    try:
        result = ("result", function(*args, events=send) if with_events else function(*args))
    except Exception as exc:  # noqa: BLE001 - re-raised in the parent
        result = ("error", exc)
    sender.send(result)
    sender.close()


# ------------------------------------------------------------------------------ long-lived workers

class Worker:
    """A child interpreter that runs one call at a time, for as long as it lives.

    Started with ``subprocess`` (not multiprocessing), so it also starts inside daemonic processes
    such as Dask's workers, and needs no importable main script. The child is in its own session, so
    a Ctrl-C at the terminal reaches only the parent, which decides what to stop; the child exits by
    itself when the parent dies (a lifeline pipe the parent never writes to reaches end of file).

    env : extra environment variables of the child (e.g. BAKER_THREADS).
    warm : "module:function" the child calls as soon as it starts, before it waits for the first
        call (e.g. baker.pipeline:warm_up, which imports what jobs need: the imports then overlap
        whatever the parent does before it submits); a failure there is ignored (the call that
        needs the module reports it).
    server : a ForkServer: the child is forked from it (already warmed: ``warm`` is then the
        server's) instead of started afresh; a server that is gone falls back to a fresh start.
    Calls: ``submit`` one, then ``receive`` its messages when ``connection`` is readable (see
    ``multiprocessing.connection.wait``), or ``call`` for both in one blocking step.
    """

    def __init__(self, *, env=None, warm=None, server=None):
        tasks_read, tasks_write = os.pipe()
        results_read, results_write = os.pipe()
        lifeline_read, self._lifeline = os.pipe()
        child_fds = (tasks_read, results_write, lifeline_read)
        self.process = server.fork(child_fds, env or {}) if server is not None else None
        if self.process is None:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "baker.isolate", *map(str, child_fds), *([warm] if warm else [])],
                pass_fds=child_fds, env=_child_env(env), stdin=subprocess.DEVNULL, start_new_session=True)
        for fd in child_fds:
            os.close(fd)
        self._tasks = Connection(tasks_write, readable=False)
        self.connection = Connection(results_read, writable=False)
        self.busy, self.deadline, self._trace_path, self._timeout_s = False, None, None, 0
        self._closing = False

    @property
    def pid(self):
        return self.process.pid

    def submit(self, function, *args, with_events=True, trace_path=None, log_path=None, timeout_s=0, env=None):
        """Start ``function(*args, events=send)`` (``function(*args)`` without events) in the child.

        env : environment variables set in the child for this call and the ones after it.
        function : a module-level function (pickled by name), as are args and the result.
        trace_path : where the child's faulthandler writes a native stack trace during this call.
        log_path : the child's stdout and stderr (file descriptors 1 and 2, so native libraries'
            output too) and a line per event go to this file during the call; None: unchanged.
        timeout_s : seconds the call may take (0 = no limit); see ``expired`` and ``abort``.
        """
        self._tasks.send((function, args, with_events, str(trace_path) if trace_path else None,
                          str(log_path) if log_path else None, dict(env or {})))
        self.busy, self._trace_path, self._timeout_s = True, trace_path, timeout_s
        self.deadline = time.monotonic() + timeout_s if timeout_s else None

    def receive(self):
        """The next message of the running call: ("event", event tuple), ("result", value), ("error",
        the exception the function raised) or ("failed", ChildFailed) when the child died (the
        worker is then closed; start a new one)."""
        try:
            kind, value = self.connection.recv()
        except (EOFError, OSError):
            return "failed", self._failure()
        if kind != "event":
            self.busy, self.deadline = False, None
        return kind, value

    def call(self, function, *args, on_event=None, **options):
        """``submit`` and wait: the function's result; its exception re-raised; ChildFailed when the
        child crashed or timed out."""
        self.submit(function, *args, with_events=on_event is not None, **options)
        while True:
            remaining = None if self.deadline is None else max(0.0, self.deadline - time.monotonic())
            if not self.connection.poll(remaining):
                raise self.abort(f"timed out after {self._timeout_s:g} s")
            kind, value = self.receive()
            if kind == "event":
                on_event(*value)
            elif kind == "result":
                return value
            else:
                raise value

    def expired(self) -> bool:
        return self.deadline is not None and time.monotonic() >= self.deadline

    def abort(self, how):
        """Stop the running call: SIGABRT first (faulthandler then writes where it was stuck), SIGKILL
        if that does not end it within 2 s. Returns the ChildFailed to report (the worker is closed)."""
        self.process.send_signal(signal.SIGABRT)
        try:
            self.process.wait(timeout=2)
        except subprocess.TimeoutExpired:
            self.process.kill()
        return self._failure(how)

    def kill(self):
        """End the child now (SIGKILL) and close the pipes."""
        if self.process.poll() is None:
            self.process.kill()
        self.process.wait()
        self._close_pipes()

    def close(self, *, wait=True):
        """Ask an idle child to exit; with wait, wait for it (killed if it has not within 10 s).
        ``close(wait=False)`` on several workers, then ``close()`` on each, ends them together."""
        if self._lifeline is None:
            return
        if not self._closing:
            self._closing = True
            try:
                self._tasks.send(None)
            except OSError:
                pass
        if not wait:
            return
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self._close_pipes()

    def _failure(self, how=None):
        code = self.process.wait()
        self._close_pipes()
        if how is None and code is None:
            how = "ended (its exit status is unknown: the fork server that started it is gone)"
        elif how is None:
            how = f"crashed with {signal.Signals(-code).name}" if code < 0 else f"exited with code {code}"
            if code == -signal.SIGKILL:
                how += " (killed: out of memory, or by a user)"
        failure = ChildFailed(how, _read_trace(self._trace_path))
        if self._trace_path is not None:
            Path(self._trace_path).unlink(missing_ok=True)
        self.busy = False
        return failure

    def _close_pipes(self):
        for connection in (self._tasks, self.connection):
            connection.close()
        if self._lifeline is not None:
            os.close(self._lifeline)
            self._lifeline = None


def _child_env(env):
    """The environment of a fresh child interpreter: this one's, ``env``, and baker importable."""
    package_root = str(Path(baker.__file__).resolve().parents[1])
    python_path = os.pathsep.join(p for p in (package_root, os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, **(env or {}), "PYTHONPATH": python_path}


def _warm(warm):
    """Call ``warm`` ("module:function") with the garbage collector off, then freeze what it made.

    The warm-up's imports make ~190,000 objects and almost no garbage (0.6 MiB more memory without
    collections): collecting while they were made took 10-30% of the warm-up (docs/farm.md). Frozen
    (``gc.freeze``), they are never traversed again by this process's collections nor by those of
    the workers forked from it (whose collections then also leave the pages they share with the
    server unwritten: the fork recipe of the gc module's documentation)."""
    if warm:
        module, name = warm.split(":")
        gc.disable()
        try:
            getattr(importlib.import_module(module), name)()
        except Exception:  # noqa: BLE001, S110 - the call that needs it reports the problem
            pass
        finally:
            gc.freeze()
            gc.enable()


def _serve(tasks_fd, results_fd, lifeline_fd, warm=None):
    """The child's loop: run each call it is sent until it is sent None or the parent is gone."""
    threading.Thread(target=_exit_with_parent, args=(lifeline_fd,), daemon=True).start()
    tasks, results = Connection(tasks_fd, writable=False), Connection(results_fd, readable=False)
    _warm(warm)
    while True:
        try:
            message = tasks.recv()
        except EOFError:
            return
        if message is None:  # nothing is open between calls: skip the interpreter's slow tear-down
            os._exit(0)
        function, args, with_events, trace_path, log_path, env = message
        os.environ.update(env)
        with _call_files(trace_path, log_path) as log:
            started = time.perf_counter()

            def send(*event, started=started):
                if log is not None:
                    log.write(f"{time.perf_counter() - started:8.2f} s  {' '.join(map(str, event))}\n".encode())
                results.send(("event", event))

            try:
                outcome = ("result", function(*args, events=send) if with_events else function(*args))
            except Exception as exc:  # noqa: BLE001 - re-raised in the parent
                outcome = ("error", exc)
        try:
            results.send(outcome)
        except Exception as exc:  # noqa: BLE001 - e.g. an exception that does not pickle
            results.send(("error", RuntimeError(f"{type(outcome[1]).__name__}: {outcome[1]} ({exc})")))


class _call_files:
    """During one call: faulthandler writes to ``trace_path``; fds 1 and 2 go to ``log_path``."""

    def __init__(self, trace_path, log_path):
        self.trace_path, self.log_path = trace_path, log_path

    def __enter__(self):
        self.trace = self.log = None
        if self.trace_path is not None:
            self.trace = open(self.trace_path, "w")
            faulthandler.enable(file=self.trace)
        if self.log_path is not None:
            sys.stdout.flush()
            sys.stderr.flush()
            self.log = open(self.log_path, "wb", buffering=0)
            started = datetime.now().isoformat(timespec="milliseconds")
            self.log.write(f"baker {baker.__version__} worker pid {os.getpid()}, call started {started}\n".encode())
            self.saved = os.dup(1), os.dup(2)
            os.dup2(self.log.fileno(), 1)
            os.dup2(self.log.fileno(), 2)
        return self.log

    def __exit__(self, *exc):
        if self.log is not None:
            sys.stdout.flush()
            sys.stderr.flush()
            for fd, saved in zip((1, 2), self.saved):
                os.dup2(saved, fd)
                os.close(saved)
            self.log.close()
        if self.trace is not None:
            faulthandler.disable()
            self.trace.close()
            Path(self.trace_path).unlink(missing_ok=True)
        return False


def _exit_with_parent(lifeline_fd):
    os.read(lifeline_fd, 1)  # returns at end of file: the parent's end closed, by exit or crash
    os._exit(70)


# ------------------------------------------------------------------------------------ fork server

class ForkServer:
    """A child interpreter (``python -m baker.isolate --fork-server``) that calls ``warm`` once, then
    forks a Worker's child for each ``fork`` request: the pool's workers start in milliseconds,
    already warmed, and share the warmed interpreter's pages until they write them.

    The server is single-threaded and forks from its main loop, so a child inherits no thread and
    no lock held by one: the warm-up only imports modules and loads compiled kernels (no ray
    casting, no thread pool, no Embree device). It reaps its children and sends their exit
    statuses here (``_Forked.wait``). It exits when this process closes its end of the socket
    (``close``) or dies; the workers it forked keep their own lifelines to this process.
    Like Worker, it is in its own session: a Ctrl-C at the terminal reaches only this process.
    """

    def __init__(self, *, warm=None, forked=None):
        """warm : "module:function" the server calls once before it serves (see Worker).
        forked : (pid, socket) of a server this process forked itself (baker.__main__, which then
            runs ``serve_forks`` in the child), adopted instead of starting one."""
        self._pids, self._codes, self._requests = {}, {}, 0
        self.process = self._socket = None
        if forked is not None:
            pid, self._socket = forked
            self.process = _Child(pid)
            return
        try:
            ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        except (AttributeError, OSError):  # no such sockets (macOS): every worker starts afresh
            return
        self.process = subprocess.Popen(
            [sys.executable, "-m", "baker.isolate", "--fork-server", str(theirs.fileno()), *([warm] if warm else [])],
            pass_fds=(theirs.fileno(),), env=_child_env(None), stdin=subprocess.DEVNULL, start_new_session=True)
        theirs.close()
        self._socket = ours

    @property
    def alive(self) -> bool:
        return self._socket is not None

    def fork(self, fds, env):
        """Ask for a child serving on ``fds`` (tasks, results, lifeline: see Worker) with ``env``
        added to its environment; returns its process handle (``_Forked``), or None when the
        server is gone (start the worker afresh instead)."""
        if self._socket is None:
            return None
        self._requests += 1
        try:
            socket.send_fds(self._socket, [pickle.dumps((self._requests, dict(env)))], list(fds))
        except OSError:
            self._gone()
            return None
        return _Forked(self, self._requests)

    def _read(self, timeout):
        """Take one message from the server (None: none within ``timeout`` s, or the server is gone)."""
        if self._socket is None or not select.select([self._socket], [], [], timeout)[0]:
            return None
        try:
            message = self._socket.recv(1 << 16)
        except OSError:
            message = b""
        if not message:
            self._gone()
            return None
        kind, key, value = pickle.loads(message)
        (self._pids if kind == "forked" else self._codes)[key] = value
        return kind

    def _until(self, ready, timeout):
        """Read messages until ``ready()`` or ``timeout`` s (None: no limit) or the server is gone."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while not ready() and self._socket is not None:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if self._read(remaining) is None and deadline is not None and time.monotonic() >= deadline:
                break
        return ready()

    def _gone(self):
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def close(self):
        """Stop the server (its forked workers are closed on their own: see Worker.close)."""
        self._gone()
        try:
            if self.process is not None:
                self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.kill()

    def kill(self):
        self._gone()
        if self.process is not None:
            if self.process.poll() is None:
                self.process.kill()
            self.process.wait()


class _Forked:
    """The process handle of a worker a ForkServer forked: what Worker uses of subprocess.Popen."""

    def __init__(self, server, request):
        self._server, self._request = server, request
        self.returncode = None

    @property
    def pid(self):
        """The child's process id (waits for the server to have forked it; None if it never did)."""
        self._server._until(lambda: self._request in self._server._pids, None)
        return self._server._pids.get(self._request)

    def poll(self):
        return self.wait(timeout=0) if self._exited(0) else None

    def wait(self, timeout=None):
        """Its exit code (negative: the signal), as Popen.wait; None when the server is gone before
        it reported it (the child is then waited for by its disappearance)."""
        if self.returncode is None and not self._exited(timeout):
            raise subprocess.TimeoutExpired(f"worker {self.pid}", timeout)
        return self.returncode

    def _exited(self, timeout):
        pid = self.pid
        if pid is None or self.returncode is not None:
            return True
        server = self._server
        if server._until(lambda: pid in server._codes, timeout):
            self.returncode = server._codes.pop(pid)
            return True
        if server.alive:
            return False
        deadline = None if timeout is None else time.monotonic() + timeout
        while deadline is None or time.monotonic() < deadline:  # no server to report it: wait for it to end
            if _ended(pid):
                return True
            time.sleep(0.05)
        return False

    def send_signal(self, signum):
        if self.pid is not None and self.returncode is None and not self._exited(0):
            os.kill(self.pid, signum)

    def kill(self):
        self.send_signal(signal.SIGKILL)


class _Child:
    """The process handle of a child this process forked itself: what ForkServer uses of subprocess.Popen."""

    def __init__(self, pid):
        self.pid, self.returncode = pid, None

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout=None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(f"fork server {self.pid}", timeout)
            time.sleep(0.005)
        return self.returncode

    def kill(self):
        if self.poll() is None:
            os.kill(self.pid, signal.SIGKILL)


def _ended(pid) -> bool:
    """Whether process ``pid`` has ended: gone, or a zombie (its parent, the fork server, died
    before reaping it, and the process it was handed to need not reap it: a container's first
    process often does not)."""
    try:
        with open(f"/proc/{pid}/stat") as file:
            return file.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except (OSError, IndexError):
        return True


def _fork_server(control_fd, warm=None):
    """The server's loop (see ForkServer): warm once, then fork a worker child per request and
    report each child's exit status, until the parent closes the socket or dies."""
    control = socket.socket(fileno=control_fd)
    _warm(warm)
    wake_read, wake_write = os.pipe()  # SIGCHLD wakes the select below
    os.set_blocking(wake_write, False)
    signal.set_wakeup_fd(wake_write)
    signal.signal(signal.SIGCHLD, lambda *_: None)
    children = 0
    while True:
        ready = select.select([control, wake_read], [], [])[0]
        if wake_read in ready:
            os.read(wake_read, 4096)
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            children -= 1
            _report(control, ("exited", pid, os.waitstatus_to_exitcode(status)))
        if control not in ready:
            continue
        try:
            message, fds, _, _ = socket.recv_fds(control, 1 << 16, 3)
        except OSError:
            message = b""
        if not message:  # the parent closed its end or died
            os._exit(0)
        request, env = pickle.loads(message)
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the worker: none of the server's state
            signal.set_wakeup_fd(-1)
            signal.signal(signal.SIGCHLD, signal.SIG_DFL)
            for fd in (control.detach(), wake_read, wake_write):
                os.close(fd)
            os.environ.update(env)
            code = 0
            try:
                _serve(*fds)
            except BaseException:  # noqa: BLE001 - reported as the exit code; the parent names the job
                import traceback

                traceback.print_exc()
                code = 1
            finally:
                os._exit(code)
        for fd in fds:
            os.close(fd)
        children += 1
        _report(control, ("forked", request, pid))


def serve_forks(control_fd, warm=None):
    """In a child that a bare ``baker`` process forked before its own imports (baker.__main__):
    become the fork server ``python -m baker.isolate --fork-server`` would be (its own session,
    stdin from /dev/null, no other inherited file, baker importable as _child_env makes it), then
    serve (``_fork_server``); never returns."""
    try:
        os.setsid()
        null = os.open(os.devnull, os.O_RDONLY)
        os.dup2(null, 0)
        os.close(null)
        os.closerange(3, control_fd)
        os.closerange(control_fd + 1, os.sysconf("SC_OPEN_MAX"))
        os.environ["PYTHONPATH"] = _child_env(None)["PYTHONPATH"]
        _fork_server(control_fd, warm)
    except BaseException:  # noqa: BLE001 - the parent sees the server gone and starts workers afresh
        import traceback

        traceback.print_exc()
    finally:
        os._exit(1)


def _report(control, message):
    try:
        control.send(pickle.dumps(message))
    except OSError:  # the parent is gone
        os._exit(0)


if __name__ == "__main__":
    if sys.argv[1] == "--fork-server":
        _fork_server(int(sys.argv[2]), *sys.argv[3:4])
    else:
        _serve(*map(int, sys.argv[1:4]), *sys.argv[4:5])
