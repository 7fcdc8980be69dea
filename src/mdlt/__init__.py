"""mdlt: Music to Dance as Language Translation, for a UR3 robot arm."""

import os

# OpenMP threads (torch's) that wait at a barrier sleep instead of spinning: with spinning, one process
# on another core made a 2-thread training step 3x slower, with sleeping 1.9x (bench/train.py --load).
# Read when torch starts its thread pool, so it holds when mdlt is imported first; set it to override.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"
