"""The security suite runs on the service fixtures of tests/api: every test body on SQLite and PostgreSQL."""

from tests.api.conftest import (  # noqa: F401 - fixtures, found by pytest through this import
    _pg_migrated,
    _sqlite_template,
    api,
    database_url,
    demo_file,
    other_demo_file,
    pg_schema,
    pg_server,
    s3_endpoint,
)
