"""The version of mtnftc, in one place (read by pyproject.toml too)."""

__version__ = "0.1.0"
