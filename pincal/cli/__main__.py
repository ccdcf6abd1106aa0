"""``python -m pincal.cli``."""

from pincal.cli import main

raise SystemExit(main())
