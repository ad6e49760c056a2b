"""``python -m qfaap`` (and ``torchrun -m qfaap``) runs the CLI."""

import sys

from .cli import main

sys.exit(main())
