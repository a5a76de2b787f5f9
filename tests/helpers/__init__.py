"""Helpers shared by the test layers (importable as `helpers`: pyproject.toml puts tests/ on
pytest's path). Fixtures stay in the conftest.py files; what a test module imports is here."""
