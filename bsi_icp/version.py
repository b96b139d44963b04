"""The package version (one place; ``bsi_icp.__version__`` and the sweep store read it)."""

__version__ = "0.1.0"
