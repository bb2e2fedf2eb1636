"""`run_main(main)`: a command's errors as one line and exit status 2 (`--debug`: the traceback).

Bad input raises ValueError / FileNotFoundError (and a held lock LockHeldError)
naming the value; a user needs that sentence, not the stack. `--debug`
anywhere on the command line is removed before `main` parses its arguments and
lets the exception propagate.
"""
import sys

from unipi_jax.locks import LockHeldError

USER_ERRORS = (ValueError, FileNotFoundError, NotADirectoryError, LockHeldError)


def run_main(main, prog=None):
  """Calls `main()`; a user error becomes `prog: error: <one line>` on stderr and exit 2."""
  debug = "--debug" in sys.argv[1:]
  if debug:
    sys.argv = [a for a in sys.argv if a != "--debug"]
  try:
    return main()
  except USER_ERRORS as e:
    if debug:
      raise
    prog = prog or sys.argv[0]
    text = "; ".join(line.strip() for line in str(e).splitlines() if line.strip())
    print(f"{prog}: error: {text} (--debug: the traceback)", file=sys.stderr, flush=True)
    sys.exit(2)
