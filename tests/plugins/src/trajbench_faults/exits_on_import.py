"""A plugin module that ends the interpreter when it is imported."""

import sys

sys.exit(3)
