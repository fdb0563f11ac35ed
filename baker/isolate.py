"""Run a function in a spawned child process, so that a native crash (a segfault in a C extension),
a hang or an out-of-memory kill becomes an exception in the caller instead of a dead batch.

Used by every job (baker.pipeline.run_job_isolated) and by the xatlas unwrap (baker.unwrap).
"""

import faulthandler
import multiprocessing
import signal
import sys
import time
from pathlib import Path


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
