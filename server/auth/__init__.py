"""Authentication, roles, the control lease and the audit log.

:class:`~server.auth.service.Auth` bundles them for one database; the FastAPI
dependencies are in :mod:`server.auth.deps`. See docs/security.md. This package's
``__init__`` imports nothing, so that :mod:`server.auth.roles` stays light enough for the
command tree's help.
"""
