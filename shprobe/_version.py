"""The package's version, in a module of its own so that any module can name it without importing
the package's ``__init__`` (which imports nearly every module). Kept equal to ``pyproject.toml``'s."""

__version__ = "0.1.0"
