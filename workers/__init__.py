"""Celery task shells: ids in, call the same functions the CLI calls."""
