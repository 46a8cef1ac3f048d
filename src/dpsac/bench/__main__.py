"""``python -m dpsac.bench``: ``dpsac bench`` itself, and the fresh process each of its measurements runs in."""

from __future__ import annotations

import sys

from dpsac.bench import main

sys.exit(main())
