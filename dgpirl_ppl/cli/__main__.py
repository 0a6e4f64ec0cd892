"""``python -m dgpirl_ppl.cli``: the same as the ``dgpirl-ppl`` command."""

import sys

from . import main

sys.exit(main())
