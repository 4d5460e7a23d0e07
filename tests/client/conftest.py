from tests.service.conftest import engine, make_server, server  # noqa: F401  (real servers)
