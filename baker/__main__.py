"""The `baker` command (and ``python -m baker``): for ``baker run``, the fork server of the job
workers (baker.isolate.ForkServer) is started before the command line's own imports (rich,
pydantic, the config models: about half a second), so that its imports (numpy, numba, trimesh and
baker's compiled kernels) overlap them and the config load; then baker.cli takes over (and stops
the server if it is not needed).

When the command returns, the process ends without the interpreter's tear-down (``os._exit``,
after flushing stdout and stderr): freeing numpy's, pydantic's and rich's modules object by object
took 0.2 s of CPU at the end of every run, and by then everything baker wrote is closed and
renamed into place, its workers and fork server have ended and a Dask client is closed. An exit
through an exception (argparse's usage errors, ``--help``, ``--version``, Ctrl-C outside a run)
takes the ordinary way.
"""

import os
import sys


def main() -> int:
    started = []
    if sys.argv[1:2] == ["run"]:
        from baker.isolate import ForkServer  # light: the standard library and baker's version

        started.append(ForkServer(warm="baker.pipeline:warm_up"))
    from baker.cli import main as cli_main

    code = cli_main(started=started)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
