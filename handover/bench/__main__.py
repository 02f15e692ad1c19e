"""`python -m handover.bench`: the same as `handover bench`."""

import sys

from handover.bench.cli import main

sys.exit(main())
