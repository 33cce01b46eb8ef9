"""``python -m grasp_planner`` runs the service."""

from grasp_planner.main import main

raise SystemExit(main())
