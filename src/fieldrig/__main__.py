import sys

from fieldrig.cli import main

sys.exit(main())
