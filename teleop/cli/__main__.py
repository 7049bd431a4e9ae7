"""``python -m teleop.cli``: the ``teleop`` command (what ``teleop up`` starts its children with)."""

import sys

from teleop.cli import main

sys.exit(main())
