"""``python -m piezoarm_ros.cli``: the ``piezoarm`` command."""
import sys

from . import main

sys.exit(main())
