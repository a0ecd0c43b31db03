"""`python -m mjxdart ...`: the command line (mjxdart.cli), as the `mjxdart` script runs it."""

import sys

from mjxdart.cli import main

sys.exit(main())
