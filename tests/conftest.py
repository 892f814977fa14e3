import sys
from pathlib import Path

# Tests import the shared factories as a plain module.
sys.path.insert(0, str(Path(__file__).resolve().parent))
