"""``python -m grasp_operator`` is the ``grasp`` CLI."""

from grasp_operator.cli import main

raise SystemExit(main())
