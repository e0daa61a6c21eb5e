"""``python -m rwarp``: the ``rwarp`` command."""

import sys

from rwarp.cli import main

sys.exit(main())
