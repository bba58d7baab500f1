"""``python -m aamcore`` runs the command line."""

import sys

from aamcore.cli.main import main

sys.exit(main())
