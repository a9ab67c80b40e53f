import os
import sys

# Tests import their shared fixtures (e.g. the toy env) as plain modules.
sys.path.insert(0, os.path.dirname(__file__))
