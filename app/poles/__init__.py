"""Poles: listing, details, history, Pole-Images."""
