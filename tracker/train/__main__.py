"""`python -m tracker.train --config F` / `torchrun --nproc_per_node N -m tracker.train --config F`."""
from __future__ import annotations

import sys

from tracker.train.cli import main

if __name__ == "__main__":
    sys.exit(main())
