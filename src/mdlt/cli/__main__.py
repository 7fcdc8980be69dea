"""`python -m mdlt.cli`: the `mdlt` command."""

import sys

from mdlt.cli import main

sys.exit(main())
