import sys

from decplm.cli import main

sys.exit(main())
