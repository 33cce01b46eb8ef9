"""grasp_operator: the ``grasp`` command-line interface to a running zgrasp stack."""
