import sys

from sb3_invariant_mbrl.offline.cli import main

sys.exit(main())
