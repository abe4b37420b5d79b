from duav.bench.common import main

raise SystemExit(main())
