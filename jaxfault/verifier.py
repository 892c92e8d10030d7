"""The stepwise verifier, by its first name: :mod:`jaxfault.monitor` is its home.

``from jaxfault.verifier import Verifier, VerifierConfig`` keeps working; new code imports
from :mod:`jaxfault.monitor`.
"""

from jaxfault.monitor import *  # noqa: F403
from jaxfault.monitor import __all__  # noqa: F401
