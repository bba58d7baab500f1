"""``python -m aamcore`` runs the command line."""

import sys

from aamcore.cli.main import console_main

sys.exit(console_main())
