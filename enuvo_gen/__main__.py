"""`python -m enuvo_gen` is the `enuvo-gen` command."""
import sys

from .cli import main

sys.exit(main())
