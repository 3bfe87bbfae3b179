from pixviz.cli import main

raise SystemExit(main())
