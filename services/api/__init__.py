"""The job API (FastAPI): generation jobs, datasets, policies, health. ``create_app()`` builds it."""
