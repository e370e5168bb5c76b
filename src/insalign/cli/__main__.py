"""``python -m insalign.cli``: the ``align`` console script."""

import sys

from insalign.cli import main

sys.exit(main())
