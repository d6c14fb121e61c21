"""Thin alias kept for old instructions: ``python3 benchmarks/run.py [options]`` is
``python3 -m benchmarks [options]`` (see `benchmarks.runner`)."""

import sys
from pathlib import Path

if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from benchmarks.runner import main

    sys.exit(main())
