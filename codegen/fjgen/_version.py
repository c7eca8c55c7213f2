"""fjgen's version, on the lowest floor so that every module may name it."""

__version__ = "0.1.0"
