import sys

from toonface.apps.cli import main

sys.exit(main())
