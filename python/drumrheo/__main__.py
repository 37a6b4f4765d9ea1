import sys

from drumrheo.cli import main

sys.exit(main())
