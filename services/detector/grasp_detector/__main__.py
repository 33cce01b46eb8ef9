"""``python -m grasp_detector`` runs the service."""

from grasp_detector.main import main

raise SystemExit(main())
