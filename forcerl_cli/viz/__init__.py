"""Progress display, Rerun logging and matplotlib figures."""
