"""Entry point: ``python -m duav.monitor --connect tcp/ROBOT:7447 [--prefix duav] ...``."""

from duav.runtime.monitor import main

if __name__ == "__main__":
    raise SystemExit(main())
