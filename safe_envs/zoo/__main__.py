"""``python -m safe_envs.zoo SCRIPT [ARGS ...]``: see :mod:`safe_envs.zoo`."""

import sys

from ..agents.extras import MissingExtra
from . import main

try:
    main()
except (ValueError, MissingExtra) as error:
    sys.exit(f"safe_envs.zoo: {error}")
