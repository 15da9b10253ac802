"""The command line: `main.py` holds the lazy registry; one module per command."""
