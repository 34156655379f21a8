"""``python -m ferrofem`` is the ``ferrofem`` command."""

import sys

from .cli import main

sys.exit(main())
