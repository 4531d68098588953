"""``python -m oavc`` is the ``oavc`` command."""

import sys

from oavc.cli import main

sys.exit(main())
