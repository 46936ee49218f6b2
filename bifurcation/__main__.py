import sys

from bifurcation.cli import main

sys.exit(main())
