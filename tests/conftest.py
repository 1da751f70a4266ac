import sys
from pathlib import Path

# The tests share small synthetic data in tests/strokes.py.
sys.path.insert(0, str(Path(__file__).parent))
