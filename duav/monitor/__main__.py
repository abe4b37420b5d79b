"""Entry point: ``python -m duav.monitor --connect tcp/ROBOT:7447 [--prefix duav] ...``."""

from duav.monitor.app import main

if __name__ == "__main__":
    raise SystemExit(main())
