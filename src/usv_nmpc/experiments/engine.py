"""The job engine moved to its own package, `usv_nmpc.engine`; this name keeps older imports working."""
from ..engine import *  # noqa: F401,F403
from ..engine import __all__  # noqa: F401
