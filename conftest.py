"""Root pytest configuration: the real-router fixtures of grasp_bus.testing for every test."""

pytest_plugins = ["grasp_bus.testing"]
