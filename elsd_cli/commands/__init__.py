"""One module per ``elsd`` sub-command."""
