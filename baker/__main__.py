"""The `baker` command (and ``python -m baker``): for ``baker run``, the fork server of the job
workers (baker.isolate.ForkServer) is started before the command line's own imports (rich,
pydantic, the config models: about half a second), so that its imports (numpy, numba, trimesh and
baker's compiled kernels) overlap them and the config load; then baker.cli takes over (and stops
the server if it is not needed).
"""

import sys


def main() -> int:
    started = []
    if sys.argv[1:2] == ["run"]:
        from baker.isolate import ForkServer  # light: the standard library and baker's version

        started.append(ForkServer(warm="baker.pipeline:warm_up"))
    from baker.cli import main as cli_main

    return cli_main(started=started)


if __name__ == "__main__":
    sys.exit(main())
