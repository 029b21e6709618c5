"""Command-line interface of elsd. Holds no model code: every command calls elsd_core."""
