"""Root pytest configuration: the real-router fixtures of grasp_ops.testing for every test."""

pytest_plugins = ["grasp_ops.testing"]


def pytest_addoption(parser):
    parser.addoption(
        "--cases",
        type=int,
        default=300,
        help="property-based cases over all bus resources in tests/test_properties.py "
        "(default 300, the CI share; e.g. --cases 10000 for a long run)",
    )
