"""``python -m swarmlink`` runs the ``swarmlink`` command line."""

import sys

from .cli import main

sys.exit(main())
