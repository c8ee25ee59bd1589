"""``python -m ehopt ...``: the same as the ``ehopt`` command."""

from .cli import main

raise SystemExit(main())
