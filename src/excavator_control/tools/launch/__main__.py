"""``python -m excavator_control.tools.launch`` = ``excavator_launch``."""

import sys

from .cli import main

sys.exit(main())
