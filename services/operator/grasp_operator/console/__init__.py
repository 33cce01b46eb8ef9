"""The operator console in the browser (``grasp console``): see grasp_operator.console.server."""
