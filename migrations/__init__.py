"""Alembic migrations: the only way Discern's schema is created or changed (see server/migrate.py)."""
