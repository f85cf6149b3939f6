"""``python -m layered3d``."""

import sys

from layered3d.cli import main

sys.exit(main())
