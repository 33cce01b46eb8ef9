"""``python -m grasp_angle`` runs the service."""

from grasp_angle.main import main

raise SystemExit(main())
