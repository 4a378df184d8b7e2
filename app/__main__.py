"""``python -m app`` runs the ``uvbot`` command line."""

import sys

from app.cli import main

sys.exit(main())
