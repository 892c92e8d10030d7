import sys

from jaxfault.monitor.cli import main

sys.exit(main())
