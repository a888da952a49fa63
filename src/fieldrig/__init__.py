"""fieldrig: acquisition, control and measurement of blast shock waves with event cameras."""

__version__ = "0.1.0"
