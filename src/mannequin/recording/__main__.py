"""``python -m mannequin.recording info|recover BAG`` (see :func:`mannequin.recording.bag.main`)."""

import sys

from mannequin.recording.bag import main

sys.exit(main())
