"""``python -m grasp_sim`` runs the service."""

from grasp_sim.main import main

raise SystemExit(main())
