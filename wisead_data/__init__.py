"""wisead-data: rebuild the WiseAD corpus from the raw public releases."""

__version__ = "0.1.0"
