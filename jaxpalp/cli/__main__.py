"""``python -m jaxpalp.cli``: the ``jaxpalp`` command."""

import sys

from . import main

sys.exit(main())
