from stair_detector.cli import main

raise SystemExit(main())
