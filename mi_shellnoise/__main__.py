"""``python -m mi_shellnoise``: the ``shellnoise`` command."""
import sys

from .commands.cli import main

sys.exit(main())
