import sys

from jaxfault.audit.cli import main

if __name__ == "__main__":  # not again in a spawned worker process, which imports this
    sys.exit(main())
