"""hdmap: keep an HD road map up to date from smartphone recordings."""

__version__ = "0.1.0"
