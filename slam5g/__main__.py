"""``python -m slam5g`` is the ``slam5g`` command."""

import sys

from slam5g.entry import main

sys.exit(main())
