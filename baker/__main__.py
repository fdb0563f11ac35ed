"""The `baker` command (and ``python -m baker``): for ``baker run``, the fork server of the job
workers (baker.isolate.ForkServer) is forked from this process first thing, before the command
line's own imports (rich, pydantic, the config models: about half a second), so that its imports
(numpy, numba, trimesh and baker's compiled kernels) overlap them and the config load; then
baker.cli takes over (and stops the server if it is not needed).

When the command returns, the process ends without the interpreter's tear-down (``os._exit``,
after flushing stdout and stderr): freeing numpy's, pydantic's and rich's modules object by object
took 0.2 s of CPU at the end of every run, and by then everything baker wrote is closed and
renamed into place, its workers and fork server have ended and a Dask client is closed. An exit
through an exception (argparse's usage errors, ``--help``, ``--version``, Ctrl-C outside a run)
takes the ordinary way.
"""

import gc
import os
import sys


def main() -> int:
    gc.disable()  # during the imports, as in the fork server's warm-up (baker.isolate._warm)
    started = []
    if sys.argv[1:2] == ["run"]:
        started.append(_start_fork_server())
    from baker.cli import main as cli_main

    gc.freeze()
    gc.enable()

    code = cli_main(started=started)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _start_fork_server():
    """The workers' fork server, forked from this process while it is still bare (os, sys and socket
    imported, no thread, nothing open but the standard streams): the child starts serving within a
    millisecond, where a fresh interpreter took 0.1 s (its start-up, and baker.isolate's imports
    in both processes, before its warm-up could begin). Where fork or SOCK_SEQPACKET sockets are
    missing, the server starts as a fresh interpreter (baker.isolate.ForkServer)."""
    import socket

    warm = "baker.pipeline:warm_up"
    try:
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
    except (AttributeError, OSError):
        ours = None
    if ours is None or not hasattr(os, "fork"):
        from baker.isolate import ForkServer

        return ForkServer(warm=warm)
    pid = os.fork()
    if pid == 0:
        try:
            ours.close()
            from baker.isolate import serve_forks

            serve_forks(theirs.detach(), warm)
        finally:
            os._exit(1)
    theirs.close()
    from baker.isolate import ForkServer

    return ForkServer(forked=(pid, ours))


if __name__ == "__main__":
    sys.exit(main())
