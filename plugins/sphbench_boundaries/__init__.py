"""Built-in boundary handling methods."""

__version__ = "0.1.0"
