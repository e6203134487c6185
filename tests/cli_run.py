"""Running the tmnet command inside the test process (fast: no interpreter start, the modules already loaded)."""

import contextlib
import io

from tmnet_jax.cli import main


def run_cli(*argv) -> tuple[int, list[str]]:
    """(exit status, stderr lines) of the tmnet command in this process; a traceback fails the test."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse usage errors
            rc = exc.code
    return rc, [line for line in err.getvalue().splitlines() if line.strip()]
