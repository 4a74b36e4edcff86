"""``python -m pipeline.autopilot``: the same as ``hexfdi autopilot``."""

import sys

from pipeline.autopilot.options import main

if __name__ == "__main__":
    sys.exit(main())
