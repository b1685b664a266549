"""Shared test set-up: this folder on sys.path, so `from support.xxx import ...` works from any test dir."""
