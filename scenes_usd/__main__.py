"""``python -m scenes_usd`` is the same CLI as ``python -m scenes_usd.generate``."""

import sys

from scenes_usd.generate import main

sys.exit(main())
