"""Lets the example's own tests (tests/) import it from source, so sprl's suite runs them
without installing it; a third party runs its tests with its package installed instead."""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
