"""The package version (setup.py reads it from here)."""
VERSION = "0.1.0"
