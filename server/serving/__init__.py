"""What the web server itself enforces before a request reaches a route: connection caps
and header and body timeouts (:mod:`server.serving.connections`), and the limits and
trusted reverse proxies in one value (:mod:`server.serving.limits`). Request-body sizes
are FastAPI's ``max_body_size`` (``server.app``, per route where smaller).
docs/security.md lists every limit."""
