import sys
from pathlib import Path

# The shared problem factories (tests/problems.py) are imported as a plain module.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
