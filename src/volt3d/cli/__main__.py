import sys

from volt3d.cli import main

sys.exit(main())
