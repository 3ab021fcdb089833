"""``python -m locodata ...``: the ``locodata`` command (e.g. ``torchrun -m locodata train``)."""

import sys

from locodata.cli import main

sys.exit(main())
