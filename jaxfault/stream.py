"""``python -m jaxfault.stream``: an alias of ``python -m jaxfault.monitor``
(:mod:`jaxfault.monitor.cli`). Code imports from :mod:`jaxfault.monitor`."""

import sys

from jaxfault.monitor.cli import main

if __name__ == "__main__":
    sys.exit(main(prog="python -m jaxfault.stream"))
