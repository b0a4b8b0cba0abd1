import sys

from labctl import _interrupt

_interrupt.install()
try:
    from labctl.cli import main
except KeyboardInterrupt:  # Ctrl-C while the command-line interface is still being imported
    _interrupt.ignore_further_sigint()
    _interrupt.forget_unhandled_interrupt()
    print("labctl: interrupted", file=sys.stderr)
    sys.exit(130)

sys.exit(main())
